"""NaviBridger trains with each prior: `strnet train` with the reference NaviBridger keys drives the
validation bridge loss (weighted, against the clean actions) below half its start on the tiny
generated dataset, logs sample actions from the real sampler, and the reference YAML loads unchanged.

Set-up as tests/test_train_quality.py (tiny synthetic GNM data, 32x32, context 1, batch 4, lr 1e-3,
alpha 1e-2), with the light `convnet-small` trunk so that the three priors run in seconds. The cVAE prior
is an untrained one here (its own training is not strnet's); the bridge still has to learn x_0 from
its x_T. Observed ratios are listed in the test output.
"""

from __future__ import annotations

import pytest
import torch
from conftest import TEST_DATA
from helpers.training import tiny_config, val_rows, write_tiny_dataset

from strnet.training.config import RunConfig, load_run_config
from strnet.training.objectives import direction_category
from strnet.training.trainer import train

STEPS = 60


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("navibridger"))


@pytest.mark.slow
@pytest.mark.parametrize("prior", ["gaussian", "handcraft", "cvae"])
def test_bridge_loss_falls_for_every_prior(prior, dataset, tmp_path):
    config = tiny_config("navibridge", dataset, max_steps=STEPS, eval_at_start=True, eval_freq=10_000, print_log_freq=20,
                         distance_bias_init="none", alpha=1e-2, prior_policy=prior, obs_encoder="convnet-small",
                         image_log_freq=STEPS, num_images_log=2)
    run = train(RunConfig.from_mapping(config), run_dir=tmp_path / prior)
    values = val_rows(run, "bridge_loss_goal")
    start, end = values[0], values[STEPS]
    print(f"navibridger {prior} bridge_loss_goal: {start:.4g} -> {end:.4g} (ratio {end / start:.3f})")
    assert end < 0.5 * start, f"{prior}: {start:.4g} -> {end:.4g}"
    assert list((tmp_path / prior / "images").glob("train_*.png")), "sample actions were not plotted"


def test_reference_yaml_loads_unchanged():
    config = load_run_config(TEST_DATA / "reference_configs" / "navibridge.yaml")
    policy = config.policy
    assert config.arch == "navibridger" and policy.prior_policy == "gaussian" and policy.sigma_max == 10.0
    assert (policy.churn_step_ratio, policy.num_diffusion_iters, policy.sampler) == (0.33, 10, "euler")
    assert {"train_params", "save_freq"} <= set(config.ignored_keys())
    cvae = load_run_config(TEST_DATA / "reference_configs" / "navibridge.yaml", ["prior_policy=cvae"]).policy
    assert cvae.prior_checkpoint == "models/cvae.pth" and cvae.latent_dim == 64


def test_direction_category_bins_the_last_waypoint():
    ranges = [[0, 67.5], [67.5, 112.5], [112.5, 180], [180, 270], [270, 360]]
    ends = torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.1], [-1.0, -0.1], [0.1, -1.0], [1.0, -0.01]])
    waypoints = torch.zeros(6, 8, 2)
    waypoints[:, -1] = ends
    assert direction_category(waypoints, ranges).tolist() == [0, 1, 2, 3, 4, 4]


@pytest.mark.slow  # 35 s and 23 s in the fast selection (2 workers, load ~3)
@pytest.mark.parametrize("model_type, extra", [
    ("navibridge", {"prior_policy": "handcraft", "obs_encoder": "convnet-small", "alpha": 1e-2}),
    ("cvae", {"train_params": {"batch_size": 4, "lr": 1e-3}}),
], ids=["bridge-handcraft", "cvae-prior"])
def test_resume_is_exact(model_type, extra, tmp_path):
    """N steps straight == N/2 steps, then `strnet train --resume` (atol 0), as tests/test_train_resume.py checks for
    NoMaD: here the bridge's draws (sigma, bridge noise, the handcraft prior's per-sample seed, the states head) and
    the cVAE prior's KL annealing count must all come back from the checkpoint."""
    from helpers.training import assert_resumed_equals_straight, run_cli, write_yaml

    data = write_tiny_dataset(tmp_path, num_trajectories=5, length=16, train_frac=0.6)
    steps = 6
    config = write_yaml(tmp_path / "run.yaml", tiny_config(model_type, data, max_steps=steps, checkpoint_every=3, **extra))
    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    run_cli(["train", "-c", str(config), "--run-dir", str(straight)])
    run_cli(["train", "-c", str(config), "--run-dir", str(resumed), "--stop-after", str(steps // 2)])
    run_cli(["train", "--resume", str(resumed)])
    _, b = assert_resumed_equals_straight(straight, resumed, steps)
    if model_type == "cvae":
        assert int(b["model"]["loss_calls"]) == steps
