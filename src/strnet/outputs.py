"""Writing outputs safely: atomic files, and output folders that are never overwritten unless asked.

Every command that writes a file or a folder goes through here:

* `atomic_write_bytes` / `atomic_write_text`: a temporary file in the same folder, fsynced, renamed
  over the destination; readers see the old file or the new one, never half of one. The file gets
  the mode a plain `open()` would give (0666 minus the user's umask, 0644 typically), not the 0600
  of a temporary file.
* `atomic_file`: the same for a writer that needs a path (a video encoder, a memory map, `np.savez`):
  it writes the yielded temporary path, which is renamed over the destination when the block completes
  and removed when it fails.
* `replace_dir`: a complete temporary folder renamed to its final name, swapping out a previous one.
* `refuse_existing`: the one check "this output exists; pass --overwrite" (a missing path or an
  empty folder is fine).
* `staged_dir`: a folder is written as a hidden temporary sibling `.NAME.partial-PID` and renamed to
  NAME when complete, so an interrupted or failed command leaves no half output under the final
  name; a previous output is replaced only after the new one is complete (with `overwrite`).
  Leftover `.NAME.partial-*` siblings of interrupted runs are removed by the next run.

An `OSError` without a file name (a full disk during `write`) is re-raised naming the file, so the
CLI can say which output failed (`strnet.cli`).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

PARTIAL_INFIX = ".partial-"


class OutputExists(FileExistsError):
    """An output exists and the command was not asked to overwrite it."""


def current_umask() -> int:
    """The process umask (read from /proc where possible: setting it to read it is not thread-safe)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def name_os_error(error: OSError, path: str | os.PathLike, replace: bool = False) -> OSError:
    """The same error naming `path`: when it names no file (a full disk during `write`), or, with
    `replace`, instead of a temporary file of ours the user never asked about."""
    if error.errno is not None and (error.filename is None or replace):
        named = type(error)(error.errno, error.strerror or os.strerror(error.errno), str(path))
        named.__cause__ = error
        return named
    return error


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to a temporary file next to `path`, fsync, then rename it over `path`."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as error:
        raise name_os_error(error, path, replace=True) from error
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException as error:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(error, OSError):
            raise name_os_error(error, path, replace=str(error.filename) == tmp) from error
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode())


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path next to `path` to write; rename it over `path` when the block completes.

    On an exception the temporary file is removed and `path` is left as it was. `suffix` ends the
    temporary name (`np.save` and video encoders pick their format from it).
    """
    path = Path(path)
    temp = path.with_name(f".{path.name}.{os.getpid()}{suffix}")
    try:
        yield temp
        os.replace(temp, path)
    finally:
        temp.unlink(missing_ok=True)


def replace_dir(temp: str | os.PathLike, final: str | os.PathLike, old: str | os.PathLike | None = None) -> Path:
    """Rename the complete folder `temp` to `final`; a previous `final` is first renamed to `old` (a
    hidden sibling by default, one the writer's stale-temporary cleanup finds), then deleted."""
    temp, final = Path(temp), Path(final)
    if final.is_dir() or final.exists():
        old = Path(old) if old is not None else final.parent / f".{final.name}{PARTIAL_INFIX}old-{os.getpid()}"
        os.replace(final, old)
        os.replace(temp, final)
        shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink(missing_ok=True)
    else:
        os.replace(temp, final)
    return final


def is_nonempty(path: str | os.PathLike) -> bool:
    """Whether `path` is a file, or a folder with anything in it."""
    path = Path(path)
    if path.is_dir():
        return any(path.iterdir())
    return path.exists() or path.is_symlink()


def refuse_existing(path: str | os.PathLike, overwrite: bool, hint: str = "pass --overwrite to replace it") -> None:
    """Raise `OutputExists` if `path` is a file or a non-empty folder, unless `overwrite`."""
    path = Path(path)
    if overwrite or not is_nonempty(path):
        return
    kind = "folder is not empty" if path.is_dir() else "file exists"
    raise OutputExists(f"{path}: output {kind}; {hint}, or choose another output path")


def remove_stale_partials(final: str | os.PathLike) -> list[Path]:
    """Delete `.NAME.partial-*` siblings left by interrupted runs; return what was removed."""
    final = Path(final)
    removed = []
    if final.parent.is_dir():
        for entry in final.parent.glob(f".{final.name}{PARTIAL_INFIX}*"):
            shutil.rmtree(entry, ignore_errors=True) if entry.is_dir() else entry.unlink(missing_ok=True)
            removed.append(entry)
    return removed


@contextlib.contextmanager
def staged_dir(final: str | os.PathLike, overwrite: bool = False, hint: str = "pass --overwrite to replace it") -> Iterator[Path]:
    """Yield a temporary sibling folder of `final`; rename it to `final` when the block completes.

    Refuses an existing non-empty `final` unless `overwrite` (checked before anything is written).
    On an exception the temporary folder is removed and `final` is left as it was.
    """
    final = Path(final)
    refuse_existing(final, overwrite, hint)
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_partials(final)
        temp = final.parent / f".{final.name}{PARTIAL_INFIX}{os.getpid()}"
        temp.mkdir()
    except OSError as error:
        raise name_os_error(error, final, replace=True) from error
    try:
        yield temp
        replace_dir(temp, final)
    except BaseException as error:
        shutil.rmtree(temp, ignore_errors=True)
        if isinstance(error, OSError):
            # Name the output the user asked for, not our temporary sibling.
            where = Path(error.filename) if error.filename is not None else None
            if where is not None and where.is_relative_to(temp):
                raise name_os_error(error, final / where.relative_to(temp), replace=True) from error
            raise name_os_error(error, final) from error
        raise
