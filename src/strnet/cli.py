"""The `strnet` command line.

Each area of the package contributes its sub-commands from its own `commands` module, which defines
`register(subparsers)`; this file only collects them, so `import strnet.cli` stays fast and an area's
heavy dependencies are imported when its command runs.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

# OpenMP threads that spin while they wait turn a CPU shared with anything else (a DataLoader
# worker, the simulator's software renderer, another job) into 10-20x slower training steps (measured
# on 2 cores: 1.0 s vs 30-40 s per STRNet step). Passive waiting costs little when the CPU is idle.
# Set before torch is imported; an explicit OMP_WAIT_POLICY wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# Modules that define `register(subparsers)`; each adds one or more sub-commands.
COMMAND_MODULES = [
    "strnet.models.commands",
    "strnet.sim.commands",
    "strnet.evaluation.commands",
    "strnet.data.commands",
    "strnet.training.commands",
    "strnet.evaluation.eval_commands",
    "strnet.deploy.commands",
    "strnet.quickstart",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="strnet",
        description="Goal-image visual navigation: models, data, training, benchmark and deployment.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (ValueError, FileNotFoundError, KeyError, RuntimeError) as error:
        # Library errors carry the offending file/key/value; show them without a traceback.
        message = error.args[0] if isinstance(error, KeyError) and error.args else error
        print(f"strnet {args.command}: error: {message}", file=sys.stderr)
        return 2
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
