"""`strnet data split | check | show` end to end on small real dataset folders."""

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from strnet.cli import main
from strnet.data.splits import read_split
from strnet.data.synthetic import straight_line, write_synthetic_dataset, write_synthetic_trajectory
from strnet.data.trajectory import frame_path


def test_split_is_deterministic_and_in_reference_layout(tmp_path, capsys):
    data = tmp_path / "go_stanford"
    names = write_synthetic_dataset(data, num_trajectories=10, length=12)
    (data / ".strnet_convert").mkdir()  # converter bookkeeping is not a trajectory
    assert main(["data", "split", str(data), str(tmp_path / "splits"), "--seed", "3"]) == 0
    assert "train: 8 trajectories" in capsys.readouterr().out
    train = read_split(tmp_path / "splits" / "go_stanford" / "train")
    test = read_split(tmp_path / "splits" / "go_stanford" / "test")
    assert len(train) == 8 and len(test) == 2 and sorted(train + test) == names
    assert main(["data", "split", str(data), str(tmp_path / "again"), "--seed", "3"]) == 0
    assert read_split(tmp_path / "again" / "go_stanford" / "train") == train
    assert main(["data", "split", str(data), str(tmp_path / "other"), "--seed", "4", "--train-frac", "0.5", "--dataset-name", "gs"]) == 0
    assert len(read_split(tmp_path / "other" / "gs" / "train")) == 5


def test_check_reports_every_problem_with_its_path(tmp_path, capsys):
    data = tmp_path / "data"
    names = write_synthetic_dataset(data, num_trajectories=2, length=20)
    assert main(["data", "check", str(data), "--no-progress"]) == 0
    assert "2 trajectory folders" in capsys.readouterr().out

    position, yaw = straight_line(20)
    truncated = write_synthetic_trajectory(data, "truncated", position, yaw)
    frame_path(truncated, 4).write_bytes(frame_path(truncated, 4).read_bytes()[:150])
    missing_frame = write_synthetic_trajectory(data, "missing_frame", position, yaw)
    frame_path(missing_frame, 7).unlink()
    extra = write_synthetic_trajectory(data, "extra_frames", position, yaw)
    frame_path(extra, 20).write_bytes(frame_path(extra, 0).read_bytes())
    nan = write_synthetic_trajectory(data, "nan_pose", position, yaw)
    bad = position.copy()
    bad[3] = np.nan
    with open(nan / "traj_data.pkl", "wb") as handle:
        pickle.dump({"position": bad, "yaw": yaw}, handle)
    jump = write_synthetic_trajectory(data, "jump", position + np.array([[0, 0]] * 10 + [[50, 0]] * 10), yaw)
    no_pickle = write_synthetic_trajectory(data, "no_pickle", position, yaw)
    (no_pickle / "traj_data.pkl").unlink()
    schema = write_synthetic_trajectory(data, "bad_schema", position, yaw)
    with open(schema / "traj_data.pkl", "wb") as handle:
        pickle.dump({"pos": position}, handle)
    short_position, short_yaw = straight_line(6)
    write_synthetic_trajectory(data, "short", short_position, short_yaw)

    code = main(["data", "check", str(data), "--no-progress"])
    out = capsys.readouterr().out
    assert code == 1
    expected = [
        f"ERROR {frame_path(truncated, 4)}: cannot decode image",
        f"ERROR {missing_frame}: 1 of 20 frames missing: 7.jpg",
        f"ERROR {extra}: frame count does not match the poses: 20 poses but frames 20.jpg exist too",
        f"ERROR {nan / 'traj_data.pkl'}: non-finite pose at rows 3",
        f"ERROR {jump / 'traj_data.pkl'}: pose jumps of more than 5.0 m between frames 9 and the next",
        f"ERROR {no_pickle / 'traj_data.pkl'}: missing, but the folder holds 20 frames",
        f"ERROR {schema / 'traj_data.pkl'}: missing key(s) ['position', 'yaw']",
        f"WARNING {data / 'short'}: too short: 6 frames, a sample needs 12",
        "checked 10 trajectory folders",
    ]
    for line in expected:
        assert line in out, f"{line!r} not in:\n{out}"
    for name in names:
        assert str(data / name) not in out


def test_show_draws_a_png(tmp_path, capsys):
    data = tmp_path / "recon"
    write_synthetic_dataset(data, num_trajectories=2, length=30)
    out = tmp_path / "sample.png"
    assert main(["data", "show", str(data), "traj_001", "--index", "8", "--out", str(out), "--dataset", "recon", "--waypoint-spacing", "2"]) == 0
    with Image.open(out) as image:
        assert image.size[0] > 400 and image.size[1] > 300
    assert main(["data", "show", str(data), "traj_001", "--index", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--index 1 must be in [3, 29]" in err and "Traceback" not in err
    assert main(["data", "show", str(data), "nope", "--index", "5", "--out", str(out)]) == 2
    assert "no such trajectory folder" in capsys.readouterr().err


def test_console_script_runs_and_import_stays_light():
    script = Path(sys.executable).with_name("strnet")
    result = subprocess.run([str(script), "data", "check", "/nonexistent/dir"], capture_output=True, text=True)
    assert result.returncode == 2
    assert "strnet data: error: /nonexistent/dir: not a directory" in result.stderr and "Traceback" not in result.stderr
    probe = "import sys, strnet.data, strnet.geometry, strnet.data.commands; print(sorted(m for m in ('h5py', 'rosbags', 'matplotlib') if m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout.strip() == "[]"
