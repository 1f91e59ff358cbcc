"""Bookkeeping shared by the converters: resumable runs and their reports.

A converter turns *sources* (an HDF5 file, a bag) into trajectories. After a source is finished, a
small ledger entry `OUT_DIR/.strnet_convert/<hash of source path>.json` records the source's size and
mtime and the trajectories it produced (or why it was skipped). Re-running a conversion skips sources
whose entry matches and whose trajectories all exist, and never rewrites a finished trajectory
(trajectories are renamed into place atomically, see `strnet.data.trajectory`), so an interrupted run
re-run gives the same folder with no duplicates. A changed source is converted again.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from strnet.outputs import atomic_write_text

LEDGER_DIR = ".strnet_convert"


@dataclass
class ConversionReport:
    """What a conversion did: trajectories written now, sources already done, sources skipped with reasons."""

    written: list[str] = field(default_factory=list)
    already_done: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)

    def summary(self) -> str:
        lines = [f"skipped: {reason}" for _, reason in self.skipped]
        lines.append(
            f"{len(self.written)} trajectories written, {len(self.already_done)} sources already converted, "
            f"{len(self.skipped)} sources skipped"
        )
        return "\n".join(lines)


class SourceSkipped(Exception):
    """A source that cannot be converted; the message says why. Converters report it and go on."""


class Ledger:
    """Per-source completion records under `out_dir/.strnet_convert/`."""

    def __init__(self, out_dir: str | os.PathLike) -> None:
        self.out_dir = Path(out_dir)
        self.folder = self.out_dir / LEDGER_DIR

    def _entry_path(self, source: Path) -> Path:
        digest = hashlib.sha256(str(source.resolve()).encode()).hexdigest()[:24]
        return self.folder / f"{digest}.json"

    @staticmethod
    def _stamp(source: Path) -> list[int]:
        if source.is_dir():  # a ROS 2 bag folder: stamp its files
            files = sorted(p for p in source.rglob("*") if p.is_file())
            return [sum(p.stat().st_size for p in files), max((p.stat().st_mtime_ns for p in files), default=0)]
        stat = source.stat()
        return [stat.st_size, stat.st_mtime_ns]

    def lookup(self, source: Path, settings: dict) -> dict | None:
        """The finished entry of `source` under these settings, or None when it must be converted."""
        path = self._entry_path(source)
        if not path.is_file():
            return None
        entry = json.loads(path.read_text())
        if entry.get("stamp") != self._stamp(source) or entry.get("settings") != settings:
            return None
        if not all((self.out_dir / name).is_dir() for name in entry.get("trajectories", [])):
            return None
        return entry

    def previous_settings(self, source: Path) -> dict | None:
        """The settings of an earlier conversion of `source` that wrote trajectories here, if any."""
        path = self._entry_path(source)
        if not path.is_file():
            return None
        entry = json.loads(path.read_text())
        return entry.get("settings") if entry.get("trajectories") else None

    def record(self, source: Path, settings: dict, trajectories: list[str], skipped: str | None = None) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self._entry_path(source)
        entry = {
            "source": str(source.resolve()),
            "stamp": self._stamp(source),
            "settings": settings,
            "trajectories": trajectories,
            "skipped": skipped,
        }
        atomic_write_text(path, json.dumps(entry, indent=1))
