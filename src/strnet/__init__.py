"""strnet: goal-image visual navigation with STRNet, NoMaD and ViNT.

The public API (docs/design.md, "Public API") is imported lazily so that `import strnet` stays fast:

    strnet.build_policy(arch, **config)          # "strnet", "nomad", "vint"
    strnet.build_policy_from_yaml(path)          # reference strnetnew.yaml / nomad.yaml / vint.yaml
    strnet.load_official(path_or_state_dict, arch=None, **config)
    strnet.save_official(policy, path)
    strnet.load_policy(source, ema=None)          # any source: run folder, checkpoint, reference file
"""

from __future__ import annotations

from strnet.lazy import lazy_getattr

__version__ = "0.1.0"

_LAZY = {
    "build_policy": "strnet.models.policy",
    "build_policy_from_yaml": "strnet.models.policy",
    "list_policies": "strnet.models.policy",
    "NavPolicy": "strnet.models.policy",
    "load_official": "strnet.models.official",
    "save_official": "strnet.models.official",
    "load_policy": "strnet.loading",
}

__all__ = sorted(_LAZY) + ["__version__"]


__getattr__ = lazy_getattr(__name__, _LAZY)
