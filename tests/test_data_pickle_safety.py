"""traj_data.pkl is read without unpickling (`strnet.data.array_pickle`): no code runs, nothing crashes.

The reference files (pickles of NumPy arrays, protocols 0-5, object-dtype arrays of older GNM
releases, (N, 1) yaws, plain lists) read as `pickle.load` reads them; a seeded fuzz of mutated files
gives a ValueError naming the file or a valid result, never another exception or a crash.
"""

from __future__ import annotations

import os
import pickle
import random
import subprocess
import sys

import numpy as np
import pytest

from strnet.data.array_pickle import PickleRefused, load_array_pickle
from strnet.data.trajectory import TRAJ_DATA_FILE, parse_poses, read_poses

RNG = np.random.default_rng(0)
POSITION, YAW = RNG.normal(size=(12, 2)), RNG.normal(size=12)


def reference_pickles() -> dict[str, bytes]:
    """The shapes traj_data.pkl files come in, each as its writer pickled it."""
    cases = {f"protocol {p}": pickle.dumps({"position": POSITION, "yaw": YAW}, protocol=p) for p in range(6)}
    cases["object arrays, (N, 1) yaw"] = pickle.dumps({"position": POSITION.astype(object), "yaw": YAW[:, None]}, protocol=4)
    cases["lists of numpy scalars"] = pickle.dumps({"position": POSITION.tolist(), "yaw": [np.float64(v) for v in YAW]}, protocol=3)
    cases["float32, Fortran order, (N, 3)"] = pickle.dumps(
        {"position": np.asfortranarray(np.c_[POSITION, YAW].astype(np.float32)), "yaw": YAW.astype(np.float32)}, protocol=2)
    cases["big-endian"] = pickle.dumps({"position": POSITION.astype(">f8"), "yaw": YAW.astype(">f8")}, protocol=4)
    return cases


@pytest.mark.parametrize("name", list(reference_pickles()))
def test_reference_pickles_read_as_pickle_reads_them(name):
    data = reference_pickles()[name]
    ours = parse_poses(load_array_pickle(data, name), name)
    theirs = parse_poses(pickle.loads(data), name)
    np.testing.assert_array_equal(ours.position, theirs.position)
    np.testing.assert_array_equal(ours.yaw, theirs.yaw)
    np.testing.assert_allclose(ours.position, POSITION, atol=1e-6)


def test_arrays_equal_pickle_exactly():
    for array in (np.arange(24, dtype=np.int16).reshape(2, 3, 4), np.array([True, False]), np.zeros((0, 2)),
                  np.asfortranarray(np.arange(6.0).reshape(2, 3)), np.array(3.5), np.array([1 + 2j])):
        for protocol in (2, 4, 5):
            got = load_array_pickle(pickle.dumps({"a": array}, protocol=protocol), "x")["a"]
            assert got.dtype == array.dtype and got.shape == array.shape
            np.testing.assert_array_equal(got, array)


def test_code_is_refused_not_run(tmp_path):
    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'ran'}",))

    with pytest.raises(PickleRefused, match=r"refusing to load global (posix|os)\.system"):
        load_array_pickle(pickle.dumps({"position": Evil()}), "traj_data.pkl")
    assert not (tmp_path / "ran").exists()


def test_the_one_byte_that_crashed_numpy(tmp_path):
    """'f8' -> 'O8' made NumPy read raw float bytes as object pointers: SIGSEGV under pickle.load."""
    data = pickle.dumps({"position": POSITION, "yaw": YAW}, protocol=4)
    at = data.index(b"f8")
    corrupt = data[:at] + b"O" + data[at + 1:]
    folder = tmp_path / "traj"
    folder.mkdir()
    (folder / TRAJ_DATA_FILE).write_bytes(corrupt)
    with pytest.raises(ValueError, match=rf"{TRAJ_DATA_FILE}: cannot read: object array"):
        read_poses(folder)
    # The CLI exits with one line naming the file (in a child process: a crash would show as -11).
    result = subprocess.run([sys.executable, "-m", "strnet.cli", "data", "check", str(tmp_path), "--no-progress"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 1, result.stderr
    assert f"ERROR {folder / TRAJ_DATA_FILE}: cannot read" in result.stdout
    assert "Traceback" not in result.stderr


def mutate(data: bytes, rng: random.Random) -> bytes:
    out = bytearray(data)
    kind = rng.randrange(5)
    for _ in range(rng.randint(1, 3)):
        at = rng.randrange(len(out))
        if kind == 0:
            out[at] = rng.randrange(256)
        elif kind == 1:
            out[at] ^= 1 << rng.randrange(8)
        elif kind == 2:
            del out[at:at + rng.randint(1, 8)]
        elif kind == 3:
            out[at:at] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 4)))
        else:
            out = out[:at]  # truncated
            break
    return bytes(out)


def test_fuzzed_pickles_give_clear_errors_only():
    """2,000 seeded mutations: each is a valid result or a ValueError naming the file; nothing else escapes."""
    bases = list(reference_pickles().values())
    rng = random.Random(12)
    outcomes = {"ok": 0, "refused": 0}
    for _ in range(2000):
        data = mutate(rng.choice(bases), rng)
        try:
            poses = parse_poses(load_array_pickle(data, "fuzz/traj_data.pkl"), "fuzz/traj_data.pkl")
        except ValueError as error:
            assert str(error).startswith("fuzz/traj_data.pkl: "), error
            outcomes["refused"] += 1
        else:
            assert poses.position.dtype == np.float64 and poses.position.shape == (len(poses), 2)
            outcomes["ok"] += 1
    assert outcomes["refused"] > 1000 and outcomes["ok"] > 0, outcomes
