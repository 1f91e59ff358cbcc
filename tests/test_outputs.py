"""`strnet.outputs`: atomic files with the user's umask, output folders refused unless --overwrite,
staged folders renamed into place, and full or read-only disks named in the error."""

from __future__ import annotations

import errno
import os
import stat

import pytest

from strnet import outputs
from strnet.outputs import OutputExists, atomic_write_bytes, refuse_existing, staged_dir


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_atomic_write_uses_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "a.bin", b"x")
        assert mode(tmp_path / "a.bin") == 0o644  # not mkstemp's 0600
        os.umask(0o077)
        atomic_write_bytes(tmp_path / "b.bin", b"y")
        assert mode(tmp_path / "b.bin") == 0o600
    finally:
        os.umask(old)
    assert (tmp_path / "a.bin").read_bytes() == b"x"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.bin", "b.bin"]


def test_full_disk_names_the_file_and_leaves_the_old_one(tmp_path, monkeypatch):
    target = tmp_path / "config.yaml"
    target.write_text("old")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(outputs.os, "fsync", full)
    with pytest.raises(OSError) as caught:
        atomic_write_bytes(target, b"new")
    assert caught.value.errno == errno.ENOSPC and caught.value.filename == str(target)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["config.yaml"]  # no temporary file left


def test_refuse_existing(tmp_path):
    refuse_existing(tmp_path / "missing", overwrite=False)
    (tmp_path / "empty").mkdir()
    refuse_existing(tmp_path / "empty", overwrite=False)
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("1")
    with pytest.raises(OutputExists, match=r"full: output folder is not empty; pass --overwrite"):
        refuse_existing(tmp_path / "full", overwrite=False)
    refuse_existing(tmp_path / "full", overwrite=True)
    with pytest.raises(OutputExists, match=r"x: output file exists"):
        refuse_existing(tmp_path / "full" / "x", overwrite=False)


def test_staged_dir_renames_when_complete_and_keeps_the_old_output_on_failure(tmp_path):
    final = tmp_path / "out"
    with staged_dir(final) as temp:
        assert temp.parent == tmp_path and temp.name.startswith(".out.partial-")
        (temp / "a.txt").write_text("first")
        assert not final.exists()
    assert (final / "a.txt").read_text() == "first"
    with pytest.raises(OutputExists):
        with staged_dir(final):
            pass
    with pytest.raises(RuntimeError, match="boom"):
        with staged_dir(final, overwrite=True) as temp:
            (temp / "b.txt").write_text("second")
            raise RuntimeError("boom")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"] and (final / "a.txt").is_file()
    with staged_dir(final, overwrite=True) as temp:
        (temp / "b.txt").write_text("second")
    assert sorted(p.name for p in final.iterdir()) == ["b.txt"]  # replaced as a whole: nothing stale
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_staged_dir_removes_leftovers_of_interrupted_runs(tmp_path):
    (tmp_path / ".out.partial-999").mkdir()
    with staged_dir(tmp_path / "out") as temp:
        (temp / "a").write_text("1")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_read_only_folder_names_the_output(tmp_path, monkeypatch):
    def read_only(self, *args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", str(self))

    monkeypatch.setattr(outputs.Path, "mkdir", read_only)
    with pytest.raises(OSError) as caught:
        with staged_dir(tmp_path / "out"):
            pass
    assert caught.value.errno == errno.EROFS and caught.value.filename == str(tmp_path / "out")
