"""`torchrun --nproc_per_node 2` on CPU (gloo) follows the single-process loss trajectory.

Same config and global batch (4 = 2 ranks x 2); dropout is off (`dropout: false`) because dropout
masks are drawn per rank and cannot match a single process. Everything else random (sample order,
goals, goal masks, diffusion noise and timesteps) is drawn for the global batch, and the masked
losses divide by the global mask means, so the two runs compute the same gradients up to float
summation order. Tolerance: rtol 1e-4 on each logged loss (observed differences are ~1e-6).
"""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import pytest
import torch

from helpers.training import run_cli, tiny_config, train_rows, write_tiny_dataset, write_yaml

from strnet.training import checkpoint as ckpt

TORCHRUN = Path(sys.executable).with_name("torchrun")


@pytest.mark.slow
def test_two_process_run_matches_one_process(tmp_path):
    data = write_tiny_dataset(tmp_path, num_trajectories=5, length=16, train_frac=0.6)
    steps = 5  # crosses the epoch boundary (3 steps per epoch)
    config = write_yaml(tmp_path / "nomad.yaml", tiny_config("nomad", data, max_steps=steps, dropout=False))
    torchrun = [str(TORCHRUN if TORCHRUN.is_file() else shutil.which("torchrun")), "--standalone", "--nproc_per_node", "2"]
    run_cli(["train", "-c", str(config), "--run-dir", str(tmp_path / "ddp"), "--device", "cpu"], launcher=torchrun)
    run_cli(["train", "-c", str(config), "--run-dir", str(tmp_path / "single"), "--device", "cpu"])

    ddp, single = train_rows(tmp_path / "ddp"), train_rows(tmp_path / "single")
    assert sorted(ddp) == sorted(single) == list(range(1, steps + 1))
    for step in single:
        assert math.isclose(ddp[step], single[step], rel_tol=1e-4), (step, ddp[step], single[step])
    for metric in ("diffusion_loss", "dist_loss"):
        a, b = train_rows(tmp_path / "ddp", metric), train_rows(tmp_path / "single", metric)
        assert all(math.isclose(a[s], b[s], rel_tol=1e-4, abs_tol=1e-6) for s in b), metric

    # Rank 0 alone wrote the checkpoint; it carries both ranks' RNG states, and the weights agree.
    # Not elementwise for all: Adam divides by sqrt(v), so a parameter whose gradient is ~1e-8 moves by
    # up to lr in either direction on float-level gradient differences; those are ~1e-4 of the weights.
    saved = ckpt.load_checkpoint(tmp_path / "ddp")
    assert saved["state"]["world_size"] == 2 and len(saved["state"]["rng"]) == 2
    assert not list((tmp_path / "ddp" / ckpt.CHECKPOINTS_DIR).glob(ckpt.TEMP_PREFIX + "*"))
    reference = ckpt.load_checkpoint(tmp_path / "single")["model"]
    floats = [k for k, v in reference.items() if v.is_floating_point()]
    close = sum(int(torch.isclose(saved["model"][k], reference[k], rtol=1e-3, atol=1e-5).sum()) for k in floats)
    assert close / sum(reference[k].numel() for k in floats) > 0.999
