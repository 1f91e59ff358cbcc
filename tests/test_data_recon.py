"""convert-recon on RECON-layout HDF5 files written with h5py; output re-read against the known poses."""

import shutil

import h5py
import numpy as np
import pytest

from strnet.cli import main
from strnet.data.check import check_dataset
from strnet.data.conversion import LEDGER_DIR
from strnet.data.recon import convert_recon
from strnet.data.synthetic import synthetic_frame, turn
from strnet.data.trajectory import frame_path, list_trajectories, read_poses


def write_recon(path, n=12, layout="vlen", nan_row=None, truncate=None, seed=0):
    """A RECON-layout file: jackal/position (n, 3), jackal/yaw (n,), images/rgb_left JPEG bytes per frame."""
    position, yaw = turn(n, radius=3.0, step_angle=0.05)
    position3 = np.concatenate([position + seed, np.zeros((n, 1))], axis=1)
    if nan_row is not None:
        position3[nan_row, 0] = np.nan
    frames = [synthetic_frame(path.stem, i) for i in range(n)]
    if truncate is not None:
        frames[truncate] = frames[truncate][: len(frames[truncate]) // 3]
    with h5py.File(path, "w") as handle:
        handle["jackal/position"] = position3
        handle["jackal/yaw"] = yaw
        if layout == "vlen":
            dataset = handle.create_dataset("images/rgb_left", (n,), dtype=h5py.vlen_dtype(np.uint8))
            for i, data in enumerate(frames):
                dataset[i] = np.frombuffer(data, dtype=np.uint8)
        elif layout == "bytes":
            handle["images/rgb_left"] = np.array(frames, dtype=object).astype(bytes)
        else:  # decoded frames
            from PIL import Image
            import io

            handle["images/rgb_left"] = np.stack([np.asarray(Image.open(io.BytesIO(f)).convert("RGB")) for f in frames])
    return position3[:, :2], yaw, frames


@pytest.fixture
def recon_dir(tmp_path):
    src = tmp_path / "recon_raw"
    src.mkdir()
    truth = {}
    for k, layout in enumerate(["vlen", "bytes", "decoded"]):
        path = src / f"jackal_2019-0{k}.hdf5"
        truth[path.stem] = write_recon(path, n=10 + k, layout=layout, seed=k)
    return src, truth


def test_convert_recon_round_trip(recon_dir, tmp_path):
    src, truth = recon_dir
    out = tmp_path / "recon"
    report = convert_recon(src, out, progress=False)
    assert sorted(report.written) == sorted(truth) and not report.skipped
    assert list_trajectories(out) == sorted(truth)
    for name, (position, yaw, frames) in truth.items():
        poses = read_poses(out / name)
        np.testing.assert_array_equal(poses.position, position)
        np.testing.assert_array_equal(poses.yaw, yaw)
        if "02" not in name:  # encoded frames are copied byte for byte
            assert [frame_path(out / name, i).read_bytes() for i in range(len(frames))] == frames
        else:
            assert len(list((out / name).glob("*.jpg"))) == len(frames)
    problems, checked = check_dataset(out, context_size=1, len_traj_pred=2)
    assert checked == 3 and problems == []


def test_bad_files_are_reported_skips(tmp_path):
    src = tmp_path / "raw"
    src.mkdir()
    write_recon(src / "good.hdf5")
    write_recon(src / "nan_pose.hdf5", nan_row=4)
    write_recon(src / "truncated.hdf5", truncate=6)
    with h5py.File(src / "no_images.hdf5", "w") as handle:
        handle["jackal/position"] = np.zeros((3, 3))
        handle["jackal/yaw"] = np.zeros(3)
    (src / "not_hdf5.h5").write_bytes(b"this is not an HDF5 file")
    out = tmp_path / "out"
    report = convert_recon(src, out, progress=False)
    assert report.written == ["good"]
    reasons = dict(report.skipped)
    assert "non-finite pose at row 4" in reasons[str(src / "nan_pose.hdf5")]
    assert "images/rgb_left[6]: cannot decode image" in reasons[str(src / "truncated.hdf5")]
    assert "missing key 'images/rgb_left'" in reasons[str(src / "no_images.hdf5")]
    assert "not a readable HDF5 file" in reasons[str(src / "not_hdf5.h5")]
    assert list_trajectories(out) == ["good"]


def test_cli_rerun_after_interruption_gives_same_result(recon_dir, tmp_path, capsys):
    src, truth = recon_dir
    out = tmp_path / "out"
    assert main(["data", "convert-recon", str(src), str(out), "--no-progress"]) == 0
    first = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file() and LEDGER_DIR not in p.parts}
    # Simulate an interruption: one trajectory half written (temp folder), one renamed before its ledger entry.
    name = sorted(truth)[0]
    shutil.rmtree(out / name)
    (out / f".tmp-{name}").mkdir()
    (out / f".tmp-{name}" / "0.jpg").write_bytes(b"partial")
    shutil.rmtree(out / LEDGER_DIR)
    capsys.readouterr()
    assert main(["data", "convert-recon", str(src), str(out), "--no-progress"]) == 0
    summary = capsys.readouterr().out
    assert "1 trajectories written, 2 sources already converted, 0 sources skipped" in summary
    second = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file() and LEDGER_DIR not in p.parts}
    assert second == first
    assert main(["data", "convert-recon", str(src), str(out), "--no-progress"]) == 0
    assert "0 trajectories written, 3 sources already converted" in capsys.readouterr().out


def test_cli_reports_skips_and_input_errors_without_traceback(tmp_path, capsys):
    src = tmp_path / "raw"
    src.mkdir()
    write_recon(src / "nan.hdf5", nan_row=0)
    assert main(["data", "convert-recon", str(src), str(tmp_path / "out"), "--no-progress"]) == 1
    captured = capsys.readouterr()
    assert "skipped:" in captured.out and "non-finite pose at row 0" in captured.out
    assert main(["data", "convert-recon", str(tmp_path / "missing"), str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert "not a directory" in captured.err and "Traceback" not in captured.err
