"""Training: one trainer for every registered policy, checkpoints, EMA, DDP and logging (docs/design.md, "Training recipe").

    from strnet.training import load_run_config, train
    run_dir = train(load_run_config("nomad.yaml", ["batch_size=64"]))

Public names load lazily so `import strnet.training` does not import torch's distributed stack.
"""

from __future__ import annotations

from strnet.lazy import lazy_getattr

_LAZY = {
    "TrainConfig": "strnet.training.config",
    "RunConfig": "strnet.training.config",
    "load_run_config": "strnet.training.config",
    "train": "strnet.training.trainer",
    "load_checkpoint": "strnet.training.checkpoint",
    "export_official": "strnet.training.export",
    "seed_everything": "strnet.training.rng",
}

__all__ = sorted(_LAZY)


__getattr__ = lazy_getattr(__name__, _LAZY)
