"""The CLI's error boundary and the refusal to overwrite, one test per class of fault (issue 12).

Expected failures (bad file, config, override or value, existing output, full disk, read-only
folder) exit 2 with one line naming the path, key or value; --debug / STRNET_DEBUG=1 show the
traceback; anything else prints a traceback and asks for a report (exit 70). Every command that
writes an output refuses an existing one unless --overwrite, before any model or data is loaded.
"""

from __future__ import annotations

import errno
import os
import stat

import pytest
import torch

from helpers.training import tiny_config, write_tiny_dataset, write_yaml

from strnet import cli
from strnet.training import checkpoint as ckpt


def run(capsys, *argv: str) -> tuple[int, str]:
    code = cli.main(list(argv))
    return code, capsys.readouterr().err


def one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("data"), num_trajectories=5, length=16, train_frac=0.6)


def test_expected_error_is_one_line_and_debug_shows_the_traceback(tmp_path, capsys, monkeypatch):
    code, err = run(capsys, "data", "check", str(tmp_path / "missing"))
    assert code == 2
    assert one_line(err).startswith(f"strnet data: error: {tmp_path / 'missing'}: not a directory")
    with pytest.raises(FileNotFoundError):
        cli.main(["data", "check", str(tmp_path / "missing"), "--debug"])
    monkeypatch.setenv("STRNET_DEBUG", "1")
    with pytest.raises(FileNotFoundError):
        cli.main(["data", "check", str(tmp_path / "missing")])


def test_unexpected_error_prints_a_traceback_and_asks_for_a_report(tmp_path, capsys, monkeypatch):
    import strnet.data.check

    def bug(*args, **kwargs):
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(strnet.data.check, "check_dataset", bug)
    code, err = run(capsys, "data", "check", str(tmp_path))
    assert code == cli.EXIT_INTERNAL
    assert "Traceback" in err and "internal error: ZeroDivisionError" in err and "please report it" in err


@pytest.mark.parametrize("number, text, hint", [
    (errno.ENOSPC, "No space left on device", "the disk is full"),
    (errno.EROFS, "Read-only file system", "read-only"),
    (errno.EACCES, "Permission denied", "permission denied"),
])
def test_os_errors_name_the_path_and_the_fix(tmp_path, capsys, monkeypatch, number, text, hint):
    import strnet.data.check

    def fail(*args, **kwargs):
        raise OSError(number, text, str(tmp_path / "out.bin"))

    monkeypatch.setattr(strnet.data.check, "check_dataset", fail)
    code, err = run(capsys, "data", "check", str(tmp_path))
    assert code == 2
    assert one_line(err) == f"strnet data: error: {tmp_path / 'out.bin'}: {text} ({cli._OS_HINTS[number]})" and hint in err


def test_full_disk_while_setting_up_a_run_names_the_file(tmp_path, capsys, monkeypatch, tiny_data):
    import strnet.outputs

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(strnet.outputs.os, "fsync", full)
    config = write_yaml(tmp_path / "c.yaml", tiny_config("nomad", tiny_data, max_steps=1))
    code, err = run(capsys, "train", "-c", str(config), "--run-dir", str(tmp_path / "run"))
    assert code == 2
    assert one_line(err).startswith(f"strnet train: error: {tmp_path / 'run' / 'config.yaml'}: No space left on device")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.yaml"]  # nothing half-written left behind


def test_bad_configs_and_values_name_the_key(tmp_path, capsys, tiny_data):
    bad = tmp_path / "bad.yaml"
    bad.write_text("model_type: nomad\nbatch_size: [4\n")
    code, err = run(capsys, "train", "-c", str(bad))
    assert code == 2 and f"{bad}: invalid YAML" in one_line(err) and "line 3" in err
    config = write_yaml(tmp_path / "c.yaml", tiny_config("nomad", tiny_data, max_steps=1))
    code, err = run(capsys, "train", "-c", str(config), "lr=[1,", "--run-dir", str(tmp_path / "r"))
    assert code == 2 and "override 'lr=[1,'" in one_line(err) and "not valid YAML" in err
    big = write_yaml(tmp_path / "big.yaml", tiny_config("nomad", tiny_data, image_size="big"))
    code, err = run(capsys, "train", "-c", str(big), "--run-dir", str(tmp_path / "r"))
    assert code == 2 and "image_size='big' is invalid; expected [width, height]" in one_line(err)
    with pytest.raises(SystemExit) as caught:
        cli.main(["train", "-c", str(config), "--stop-after", "-3"])
    assert caught.value.code == 2 and "--stop-after: expected a number of steps >= 1, got -3" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.fixture()
def bad_weights(tmp_path):
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(64, 64)}, str(tmp_path / "good.safetensors"), metadata={"policy_config": "{}"})
    data = (tmp_path / "good.safetensors").read_bytes()
    (tmp_path / "truncated.safetensors").write_bytes(data[: len(data) // 2])
    (tmp_path / "random.safetensors").write_bytes(os.urandom(4096))
    return tmp_path


@pytest.mark.parametrize("name", ["truncated", "random"])
def test_corrupt_safetensors_are_named(bad_weights, capsys, name):
    path = bad_weights / f"{name}.safetensors"
    expected = f"{path}: not a readable safetensors file"
    for argv in (["export-official", str(path), str(bad_weights / "o.pth")],      # training checkpoints
                 ["export", "onnx", str(path), str(bad_weights / "onnx")],           # the deploy backend
                 ["eval", str(path), "--data", str(bad_weights)]):
        code, err = run(capsys, *argv)
        assert code == 2 and expected in one_line(err), argv
    from strnet.models.official import read_state_dict

    with pytest.raises(ValueError, match=expected):
        read_state_dict(path)


def test_corrupt_checkpoint_files_are_named(tmp_path):
    folder = tmp_path / "run" / ckpt.CHECKPOINTS_DIR / ckpt.checkpoint_name(1)
    folder.mkdir(parents=True)
    (folder / ckpt.MODEL_FILE).write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}")  # a header cut short
    with pytest.raises(ValueError, match=f"{folder / ckpt.MODEL_FILE}: not a readable safetensors file"):
        ckpt.load_checkpoint(tmp_path / "run")

    class Evil:
        def __reduce__(self):
            return (os.system, ("echo pwned",))

    torch.save({"format": ckpt.FORMAT, "step": 1, "x": Evil()}, folder / ckpt.STATE_FILE)
    with pytest.raises(ValueError, match=f"{folder / ckpt.STATE_FILE}: refused: it holds pickled Python objects"):
        ckpt.read_trainer_state(folder / ckpt.STATE_FILE)
    (folder / ckpt.STATE_FILE).write_bytes(b"PK\x03\x04garbage")
    with pytest.raises(ValueError, match=f"{folder / ckpt.STATE_FILE}: not a readable trainer state"):
        ckpt.read_trainer_state(folder / ckpt.STATE_FILE)


def test_every_writing_command_refuses_an_existing_output(tmp_path, capsys, tiny_data):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    trajectory = os.path.join(tiny_data["data_folder"], sorted(os.listdir(tiny_data["data_folder"]))[0])
    config = write_yaml(tmp_path / "c.yaml", tiny_config("nomad", tiny_data, max_steps=1))
    commands = {
        "sim generate": ["sim", "generate", "--out", str(tmp_path), "--name", "out", "--scenes", "1"],
        "navigate": ["navigate", "--checkpoint", "x.pth", "--replay", trajectory, "--out", str(out)],
        "export onnx": ["export", "onnx", "x.pth", str(out)],
        "topomap create": ["topomap", "create", str(out), "--trajectory", trajectory],
        "train (fresh run)": ["train", "-c", str(config), "--run-dir", str(out)],
        "export-official": ["export-official", "run", str(out / "keep.txt")],
        "bench": ["bench", "--policy", "expert", "--out", str(out)],
    }
    for name, argv in commands.items():
        code, err = run(capsys, *argv)
        assert code == 2, name
        assert "pass --overwrite" in one_line(err) and str(out) in err, name
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"] and (out / "keep.txt").read_text() == "mine"


def test_restart_before_the_first_checkpoint_logs_each_step_once(tmp_path, tiny_data):
    """A run killed before its first checkpoint, continued with --resume, starts at step 0 and its
    metrics.csv holds step 1 once; its files have the umask's mode (0644), not a temp file's 0600."""
    from strnet.training.config import RunConfig
    from strnet.training.loggers import read_metrics
    from strnet.training.trainer import train

    old = os.umask(0o022)
    try:
        config = RunConfig.from_mapping(tiny_config("nomad", tiny_data, max_steps=1))
        run_dir = tmp_path / "run"
        run_dir.mkdir()
        (run_dir / ckpt.CONFIG_FILE).write_text(config.to_yaml())
        (run_dir / "metrics.csv").write_text("step,epoch,split,metric,value\n1,0,train,loss,9\n1,0,train,loss,9\n")
        with pytest.raises(FileExistsError, match="continue it with --resume"):
            train(config, run_dir=run_dir)
        train(config, run_dir=run_dir, resume=True)
        rows = [r for r in read_metrics(run_dir) if r["metric"] == "loss"]
        assert [r["step"] for r in rows] == [1] and rows[0]["value"] != 9
        assert ckpt.list_checkpoints(run_dir)[-1].name == ckpt.checkpoint_name(1)
        assert stat.S_IMODE(os.stat(run_dir / "metrics.csv").st_mode) == 0o644  # rewritten atomically
    finally:
        os.umask(old)
