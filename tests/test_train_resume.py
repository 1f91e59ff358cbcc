"""Resume is exact: N steps straight == N/2 steps (--stop-after), then `strnet train --resume` (atol 0, CPU).

The run crosses an epoch boundary and resumes mid-epoch with dropout on, so the checkpoint must
carry the sampler position, the per-sample draw generator, the global RNG (dropout), the optimiser,
the schedule, the EMA and the objective's own modules (the probes of `aux_action_weight` and
`aux_goal_weight`).
A run stopped by SIGTERM mid-epoch saves the step it reached and resumes from it.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from helpers.training import assert_resumed_equals_straight, run_cli, source_env, tiny_config, write_tiny_dataset, write_yaml

from strnet.training import checkpoint as ckpt
from strnet.training.config import RunConfig
from strnet.training.loggers import read_metrics
from strnet.training.trainer import train


@pytest.mark.slow
def test_resume_is_exact(tmp_path):
    # 5 short trajectories: 3 train (15 samples -> 3 steps per epoch at batch 4), 2 test.
    data = write_tiny_dataset(tmp_path, num_trajectories=5, length=16, train_frac=0.6)
    steps = 8
    config = write_yaml(tmp_path / "nomad.yaml", tiny_config(
        "nomad", data, max_steps=steps, checkpoint_every=4, keep_checkpoints=3, image_log_freq=4, num_images_log=2,
        aux_action_weight=0.5, aux_goal_weight=0.5))
    # Every run is a fresh `strnet train` process: CPU float results depend on the thread setup
    # (denormal flushing is per thread), which is the same for processes started the same way.
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    run_cli(["train", "-c", str(config), "--run-dir", str(straight)])
    run_cli(["train", "-c", str(config), "--run-dir", str(resumed), "--stop-after", str(steps // 2)])
    assert ckpt.load_checkpoint(resumed)["state"]["step"] == steps // 2
    run_cli(["train", "--resume", str(resumed)])

    # Weights, draw generator and the logged losses agree step by step; the resumed log has no duplicate rows.
    a, b = assert_resumed_equals_straight(straight, resumed, steps)
    assert a["state"]["ema_updates"] == b["state"]["ema_updates"] == steps
    for key, value in a["state"]["aux"].items():  # the probe is run state, not part of the policy
        assert b["state"]["aux"][key].equal(value), key
    assert not any("aux" in key or "probe" in key for key in a["model"])
    assert (resumed / "images" / f"train_{ckpt.checkpoint_name(8)}.png").is_file()


def test_resume_refuses_step_changing_overrides(tmp_path):
    data = write_tiny_dataset(tmp_path, num_trajectories=5, length=16, train_frac=0.6)
    run = train(RunConfig.from_mapping(tiny_config("nomad", data, max_steps=1)), run_dir=tmp_path / "run")
    from strnet.cli import main

    assert main(["train", "--resume", str(run), "lr=0.5"]) == 2
    # A fresh run refuses a folder that already holds checkpoints.
    assert main(["train", "-c", str(write_yaml(tmp_path / "c.yaml", tiny_config("nomad", data))), "--run-dir", str(run)]) == 2


@pytest.mark.slow
def test_sigterm_saves_the_current_step_and_resume_continues(tmp_path):
    # Batch 1 over ~100 samples: an epoch is long, so only the SIGTERM handler can save the step reached.
    data = write_tiny_dataset(tmp_path, num_trajectories=6, length=40)
    config = write_yaml(tmp_path / "nomad.yaml", tiny_config("nomad", data, batch_size=1, epochs=100, checkpoint_every=0))
    run = tmp_path / "run"
    child = subprocess.Popen([sys.executable, "-m", "strnet.cli", "train", "-c", str(config), "--run-dir", str(run)],
                             env=source_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 180
        while not ((run / "metrics.csv").is_file() and any(r["split"] == "train" and r["step"] >= 3 for r in read_metrics(run))):
            assert child.poll() is None and time.monotonic() < deadline, child.communicate()[0][-3000:]
            time.sleep(0.2)
        child.send_signal(signal.SIGTERM)
        output = child.communicate(timeout=120)[0]
    finally:
        child.kill()
    assert child.returncode == 130, output[-3000:]
    saved = ckpt.load_checkpoint(run)["state"]["step"]
    assert saved >= 3 and f"interrupted: saved step {saved}" in output, output[-3000:]
    run_cli(["train", "--resume", str(run), "--stop-after", "1"])
    assert ckpt.load_checkpoint(run)["state"]["step"] == saved + 1
