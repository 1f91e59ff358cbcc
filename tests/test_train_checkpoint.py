"""Checkpoints survive SIGKILL at any moment; export-official and eval run on a trained run.

The kill test starts a child process that writes checkpoints of a real policy (NoMaD at 32x32, about
60 MB per checkpoint folder) in a loop, kills it with SIGKILL at several moments, and checks each
time that the latest checkpoint loads and that its files belong together (same step everywhere; the
weights are the ones written for that step).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import torch

from helpers.training import run_cli, source_env, tiny_config, write_tiny_dataset

from strnet.training import checkpoint as ckpt
from strnet.training.config import RunConfig
from strnet.training.trainer import train

WRITER = textwrap.dedent(
    """
    import sys, torch
    from strnet import build_policy
    from strnet.training.checkpoint import list_checkpoints, save_checkpoint
    run_dir = sys.argv[1]
    policy = build_policy("nomad", context_size=1, image_size=[32, 32])
    weights = policy.state_dict()
    done = list_checkpoints(run_dir)
    step = int(done[-1].name.split("_")[1]) if done else 0
    while True:
        step += 1
        model = {k: torch.full_like(v, float(step)) if v.is_floating_point() else v for k, v in weights.items()}
        ema = {k: v * 0.5 if v.is_floating_point() else v for k, v in model.items()}
        state = {"step": step, "marker": torch.full((1000,), float(step))}
        save_checkpoint(run_dir, step, model, ema, state, "model_type: nomad\\n", policy.config.to_dict(), keep=2)
        print(step, flush=True)
    """
)


def _check_latest(run_dir):
    saved = ckpt.load_checkpoint(run_dir)
    step = saved["state"]["step"]
    assert saved["folder"].name == ckpt.checkpoint_name(step)
    for key, value in saved["model"].items():
        if value.is_floating_point():
            assert torch.all(value == step), key
            assert torch.all(saved["ema"][key] == step * 0.5), key
    assert torch.all(saved["state"]["marker"] == step)
    return step


@pytest.mark.slow
def test_sigkill_never_leaves_an_unloadable_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    env = source_env()
    last = 0
    for delay in (0.0, 0.21, 0.47):
        child = subprocess.Popen([sys.executable, "-c", WRITER, str(run_dir)], env=env, stdout=subprocess.PIPE, text=True)
        try:
            # Wait until this child has written one checkpoint, then kill it a little later, mid-write.
            assert child.stdout.readline().strip(), "the writer produced no checkpoint"
            time.sleep(delay)
        finally:
            os.kill(child.pid, signal.SIGKILL)
            child.wait()
        step = _check_latest(run_dir)
        assert step > last
        last = step
        assert len(ckpt.list_checkpoints(run_dir)) <= 3
    # The hidden temporary folder of an interrupted write is never taken for a checkpoint, and the
    # next save removes it.
    assert all(not p.name.startswith(ckpt.TEMP_PREFIX) for p in ckpt.list_checkpoints(run_dir))


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    data = write_tiny_dataset(root, num_trajectories=5, length=16, train_frac=0.6)
    run = train(RunConfig.from_mapping(tiny_config("nomad", data, max_steps=2)), run_dir=root / "run")
    return root, run


@pytest.mark.slow
def test_export_official_writes_the_ema_weights(trained_run):
    import strnet
    from strnet.loading import load_policy

    root, run = trained_run
    out = root / "nomad_ema.pth"
    run_cli(["export-official", str(run), str(out)])
    exported = strnet.load_official(out, arch="nomad")
    ema = ckpt.load_checkpoint(run)["ema"]
    state = exported.state_dict()
    assert all(torch.equal(state[k], v) for k, v in ema.items())
    info = load_policy(run, ema=False).checkpoint_info
    assert info["weights"] == "model" and info["step"] == 2


@pytest.mark.slow
def test_eval_writes_json_and_table(trained_run):
    root, run = trained_run
    out = root / "eval.json"
    result = run_cli(["eval", str(run), "--out", str(out), "--batch-size", "8", "--num-samples", "2", "--max-batches", "1"])
    report = json.loads(out.read_text())
    metrics = report["results"]["recon"]
    for key in ("noise_loss_goal", "noise_loss_nogoal", "noise_loss_random", "dist_mse", "gc_action_mse", "uc_action_mse",
                "gc_waypoint_cos", "uc_waypoint_cos", "gc_trajectory_cos", "uc_trajectory_cos"):
        assert key in metrics and metrics[key] == metrics[key], key  # present and not NaN
    assert -1.0 <= metrics["gc_waypoint_cos"] <= 1.0
    assert {"gc_endpoint_r2", "uc_endpoint_r2", "cond_endpoint_r2"} <= set(metrics)  # NaN when the labels' end points do not vary
    assert report["checkpoint"]["weights"] == "ema" and "noise_loss_goal" in result.stdout
