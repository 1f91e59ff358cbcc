"""`strnet train` and `strnet export-official`.

    strnet train -c CONFIG.yaml [key=value ...] [--run-dir DIR]
    strnet train --resume RUN_DIR [key=value ...]       (only keys that do not change a step, e.g. epochs)
    strnet train ... --stop-after STEPS                 (end this invocation early with a checkpoint)
    torchrun --nproc_per_node N -m strnet.cli train -c CONFIG.yaml ...
    strnet export-official RUN_DIR OUT.pth [--live]

CONFIG.yaml is one of the reference training configs (strnetnew.yaml, nomad.yaml, vint.yaml) or ours,
with the same keys; see `strnet.training.config`.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _train(args: argparse.Namespace) -> int:
    from strnet.config import read_yaml
    from strnet.training.checkpoint import CONFIG_FILE
    from strnet.training.config import RESUMABLE_OVERRIDES, RunConfig, apply_overrides, load_run_config, parse_overrides
    from strnet.training.trainer import train

    if args.resume is not None:
        if args.config is not None:
            raise ValueError("--resume continues a run with its own config.yaml; do not also pass -c")
        changed = sorted({".".join(path) for path, _ in parse_overrides(args.overrides)} - RESUMABLE_OVERRIDES)
        if changed:
            raise ValueError(f"--resume: overriding {changed} would change what the steps compute; resumable keys: {sorted(RESUMABLE_OVERRIDES)}")
        config_path = Path(args.resume) / CONFIG_FILE
        config = RunConfig.from_mapping(apply_overrides(read_yaml(config_path), args.overrides), source=str(config_path))
        run_dir, resume = Path(args.resume), True
    else:
        if args.config is None:
            raise ValueError("give a config with -c CONFIG.yaml, or --resume RUN_DIR")
        config = load_run_config(args.config, args.overrides)
        run_dir, resume = args.run_dir, False
    if resume and args.overwrite:
        raise ValueError("--overwrite starts a run afresh; it does not go with --resume")
    out = train(config, run_dir=run_dir, resume=resume, device=args.device, stop_after=args.stop_after, overwrite=args.overwrite)
    print(out)
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of steps >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number of steps >= 1, got {text}")
    return value


def _export(args: argparse.Namespace) -> int:
    from strnet.outputs import refuse_existing
    from strnet.training.export import export_official

    refuse_existing(args.out, args.overwrite)
    path, info = export_official(args.run, args.out, ema=not args.live)
    print(f"wrote {path} ({info['weights']} weights of step {info['step']} from {info['source']})")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    train = subparsers.add_parser(
        "train", help="train a policy (STRNet, NoMaD, ViNT) from a training YAML; torchrun for several GPUs",
        description="Train from a reference-style YAML. Overrides: key=value (nested with dots, e.g. datasets.recon.train=...).",
    )
    train.add_argument("-c", "--config", help="training YAML (strnetnew.yaml, nomad.yaml, vint.yaml or ours), or a shipped preset: cpu_strnet.yaml, cpu_nomad.yaml")
    train.add_argument("overrides", nargs="*", help="key=value overrides, YAML-parsed (lr=3e-4 max_steps=1000 use_wandb=false)")
    train.add_argument("--run-dir", type=Path, default=None, help="run folder (default runs/<run_name>-<time>)")
    train.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue a run exactly from its latest checkpoint")
    train.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    train.add_argument("--overwrite", action="store_true", help="discard what --run-dir holds (a fresh run refuses a non-empty folder)")
    train.add_argument("--stop-after", type=_positive_int, default=None, metavar="STEPS",
                       help="end this invocation after STEPS steps with a checkpoint (the schedule stays that of the whole run)")
    train.set_defaults(func=_train)

    export = subparsers.add_parser(
        "export-official", help="write a run's EMA weights in the reference checkpoint layout (.pth)",
    )
    export.add_argument("run", help="run folder, checkpoint folder or .safetensors file")
    export.add_argument("out", help="output .pth")
    export.add_argument("--live", action="store_true", help="export the live weights instead of the EMA")
    export.add_argument("--overwrite", action="store_true", help="replace an existing OUT.pth")
    export.set_defaults(func=_export)
