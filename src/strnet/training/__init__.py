"""Training: one trainer for every registered policy, checkpoints, EMA, DDP and logging (DESIGN.md section 4).

    from strnet.training import load_run_config, train
    run_dir = train(load_run_config("nomad.yaml", ["batch_size=64"]))

Public names load lazily so `import strnet.training` does not import torch's distributed stack.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "TrainConfig": "strnet.training.config",
    "RunConfig": "strnet.training.config",
    "load_run_config": "strnet.training.config",
    "train": "strnet.training.trainer",
    "load_checkpoint": "strnet.training.checkpoint",
    "load_trained_policy": "strnet.training.export",
    "export_official": "strnet.training.export",
    "seed_everything": "strnet.training.rng",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'strnet.training' has no attribute {name!r}")
