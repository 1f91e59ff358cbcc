"""Export a trained run's weights in the reference layout (`strnet export-official`).

`export_official` writes the run's EMA (or live) weights, loaded with `strnet.loading.load_policy`,
with `strnet.save_official`, so the reference deployment stacks load our checkpoints.
"""

from __future__ import annotations

from pathlib import Path


def export_official(run: str | Path, out: str | Path, ema: bool = True) -> tuple[Path, dict]:
    """Write the run's (EMA) weights as a reference-layout `.pth`; returns (path, info)."""
    from strnet.loading import load_policy
    from strnet.models.official import save_official

    policy = load_policy(run, ema=ema)
    return save_official(policy, out), policy.checkpoint_info
