"""The `strnet` command line.

Each area of the package contributes its sub-commands from a module named for them (`commands`, or
`bench_command` / `eval_command` in evaluation), which defines `register(subparsers)`; this file only
collects them, so `import strnet.cli` stays fast and an area's heavy dependencies are imported when
its command runs.

`main` is the one error boundary: an expected failure (a bad file, config, override or value, an
existing output, an I/O error such as a full disk, a read-only folder or a port in use) prints one
line naming the path, key or value and what was expected, and exits 2; `--debug` or STRNET_DEBUG=1
shows its traceback instead. Any other exception is a bug: its traceback is printed with a request
to report it, exit 70.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import os
import sys
import traceback

# OpenMP threads that spin while they wait turn a CPU shared with anything else (a DataLoader
# worker, the simulator's software renderer, another job) into 10-20x slower training steps (measured
# on 2 cores: 1.0 s vs 30-40 s per STRNet step). Passive waiting costs little when the CPU is idle.
# Set before torch is imported; an explicit OMP_WAIT_POLICY wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

DEBUG_ENV = "STRNET_DEBUG"
EXIT_ERROR = 2  # an expected failure: bad input, bad config, I/O error (one line on stderr)
EXIT_INTERNAL = 70  # an unexpected exception (EX_SOFTWARE): traceback and a request to report it

_OS_HINTS = {
    errno.ENOSPC: "the disk is full; free some space or write elsewhere",
    errno.EDQUOT: "the disk quota is exhausted; free some space or write elsewhere",
    errno.EROFS: "the file system is read-only; choose another output folder",
    errno.EACCES: "permission denied; choose a path you can write (or read)",
    errno.EPERM: "operation not permitted; choose a path you can write (or read)",
    errno.EADDRINUSE: "another program listens there; pick another --port or stop it",
    errno.EADDRNOTAVAIL: "the address is not one of this machine's; check --host",
}


def expected_error_message(error: BaseException) -> str | None:
    """One line for an error the user can fix (bad file, config, value, I/O), None for a bug.

    Library errors carry the offending file, key or value in their message; OS errors are named
    by their file (or address) and the reason, with what to do about it.
    """
    if isinstance(error, OSError) and error.errno in _OS_HINTS and not isinstance(error, FileExistsError):
        where = error.filename if error.filename is not None else None
        if where is not None and error.filename2 is not None:
            where = f"{where} -> {error.filename2}"
        reason = error.strerror or str(error)
        return f"{where}: {reason} ({_OS_HINTS[error.errno]})" if where else f"{reason} ({_OS_HINTS[error.errno]})"
    if isinstance(error, OSError):
        if error.filename is not None and error.strerror and str(error.filename) not in str(error.strerror):
            return f"{error.filename}: {error.strerror}"
        return str(error)
    if isinstance(error, KeyError):
        return str(error.args[0]) if error.args else "missing key"
    if isinstance(error, MemoryError):
        return f"out of memory{': ' + str(error) if str(error) else ''} (a smaller batch_size, image size or dataset may fit)"
    if isinstance(error, (ValueError, RuntimeError)):
        return str(error)
    yaml = sys.modules.get("yaml")
    if yaml is not None and isinstance(error, yaml.YAMLError):
        return f"invalid YAML: {' '.join(str(error).split())}"
    return None


# Modules that define `register(subparsers)`; each adds one or more sub-commands.
COMMAND_MODULES = [
    "strnet.models.commands",
    "strnet.sim.commands",
    "strnet.evaluation.bench_command",
    "strnet.data.commands",
    "strnet.training.commands",
    "strnet.evaluation.eval_command",
    "strnet.evaluation.compare",
    "strnet.deploy.commands",
    "strnet.quickstart",
    "strnet.evaluation.experiment",
    "strnet.evaluation.embeddings",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="strnet",
        description="Goal-image visual navigation: models, data, training, benchmark and deployment.",
        epilog=f"Errors are one line; --debug (anywhere on the line) or {DEBUG_ENV}=1 shows the traceback.",
    )
    parser.add_argument("--debug", action="store_true", help=f"show tracebacks of errors (also: {DEBUG_ENV}=1)")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    subparsers.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # --debug is accepted after the sub-command too (`strnet train ... --debug`), up to a `--`.
    end = argv.index("--") if "--" in argv else len(argv)
    debug = "--debug" in argv[:end] or os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no")
    argv = [a for i, a in enumerate(argv) if not (a == "--debug" and i < end)]
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as error:  # noqa: BLE001 - the one error boundary of the command line
        if debug:
            raise
        message = expected_error_message(error)
        if message is None:
            traceback.print_exc()
            print(f"strnet {args.command}: internal error: {type(error).__name__}: {error}\n"
                  f"This looks like a bug in strnet rather than a problem with the input; please report it with the "
                  f"command line and the traceback above.", file=sys.stderr)
            return EXIT_INTERNAL
        print(f"strnet {args.command}: error: {message}", file=sys.stderr)
        return EXIT_ERROR
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
