"""A tiny config trained for 150 steps drives the validation losses well below their start (strnet, nomad, vint).

Data: the tiny synthetic GNM dataset (6 trajectories of 40 frames, straight lines and turns; 4 train,
2 test, random-texture frames), 32x32 images, context 1, batch 4, lr 1e-3 with warm-up and cosine,
seed 0; validation on the test split with the EMA weights at step 0 and step 150.

Why 150 steps and 32x32: the models are full size, and on a 2-core CPU a step costs ~0.3 s, almost
all of it in the two EfficientNet-B0 trunks (at 32x32 their cost is per-layer overhead, not pixels;
see benchmarks/train_throughput.py). 150 steps keeps the three runs near a minute each.

Thresholds (ratios end / start):
* noise-prediction MSE: an untrained UNet is at ~1.1 (the noise variance plus its own output).
  The action deltas here take a handful of values, so a denoiser that has learnt them reaches well
  below 0.2; observed ~0.1. We require < 0.5.
* distance MSE: an untrained head predicts ~0, so the start is E[d^2] ~ 45 for labels in 0..10.
  With random-texture frames the distance is not visible on unseen trajectories, so the best
  achievable is about the label variance (~10, ratio ~0.25): the test checks that the head has learnt
  the label distribution. We require < 0.5.
* ViNT action loss (x, y, cos, sin) and sampled/regressed waypoint MSE: start ~3 and ~5; the label
  mean already removes most of it; observed ratios ~0.2. We require < 0.5.
The diffusion runs use alpha 1e-2 (reference 1e-4) so that the distance term reaches the encoder in
so few steps; ViNT keeps the reference alpha 0.5 (its distance term carries a 1e-2 factor).
"""

from __future__ import annotations

import pytest

from helpers.training import tiny_config, val_rows, write_tiny_dataset

from strnet.training.config import RunConfig
from strnet.training.trainer import train

STEPS = 150
METRICS = {
    "strnet": ("noise_loss_goal", "dist_mse"),
    "nomad": ("noise_loss_goal", "dist_mse"),
    "vint": ("action_loss", "gc_action_mse", "dist_mse"),
}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("quality"))


@pytest.mark.slow
@pytest.mark.parametrize("arch", sorted(METRICS))
def test_validation_losses_fall(arch, dataset, tmp_path):
    # distance_bias_init none: the head starts at ~0 as in the reference, so the distance ratio measures
    # learning the label distribution (tests/test_train_distance.py covers the default start).
    overrides = dict(max_steps=STEPS, eval_at_start=True, eval_freq=10_000, print_log_freq=50, distance_bias_init="none")
    if arch != "vint":
        overrides["alpha"] = 1e-2
    run = train(RunConfig.from_mapping(tiny_config(arch, dataset, **overrides)), run_dir=tmp_path / arch)
    for metric in METRICS[arch]:
        values = val_rows(run, metric)
        start, end = values[0], values[STEPS]
        print(f"{arch} {metric}: {start:.4g} -> {end:.4g} (ratio {end / start:.3f})")
        assert end < 0.5 * start, f"{arch} {metric}: {start:.4g} -> {end:.4g}"
