"""NaviBridger's cVAE prior trains on its own: `strnet train` with the reference `cvae.yaml` keys (model_type: cvae)
drives the validation reconstruction loss below half its start on the tiny generated dataset, and what it writes
is accepted as the cVAE prior of a NaviBridger policy (`load_official(..., prior="cvae", prior_checkpoint=...)`,
the deployment loader) and exports to the reference's `{"net", "ema"}` file.

Set-up as tests/test_train_navibridger.py (tiny synthetic GNM data, 32x32, context 1, batch 4); the cVAE then
reads 3 x 2 x 32 x 32 = 6,144 pixel values (110,592 at the reference's 96 x 96, context 3).
"""

from __future__ import annotations

import math

import pytest
import torch
from conftest import TEST_DATA
from helpers.training import tiny_config, train_rows, val_rows, write_tiny_dataset

import strnet
from strnet.models.navibridger import CVAEPriorModel, anneal_factor, next_anneal_factor, read_cvae_checkpoint
from strnet.training import checkpoint as ckpt
from strnet.training.config import RunConfig, load_run_config
from strnet.training.trainer import train

STEPS = 200  # 60 steps of batch 4 barely move a cVAE on raw pixels (0.159 -> 0.157); 200 reach 0.062


@pytest.fixture(scope="module")
def cvae_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("cvae")
    data = write_tiny_dataset(root)
    # train_params wins over the top-level keys, as in the reference (its lr 0.5e-5 is for batch 256 and 30 epochs).
    config = tiny_config("cvae", data, max_steps=STEPS, eval_at_start=True, eval_freq=10_000, print_log_freq=20,
                         train_params={"batch_size": 4, "lr": 1e-3, "lr_gamma": 0.99, "lr_step": 1000})
    return train(RunConfig.from_mapping(config), run_dir=root / "run"), root


def test_reference_cvae_yaml_loads_unchanged():
    config = load_run_config(TEST_DATA / "reference_configs" / "cvae.yaml")
    assert config.arch == "navibridger_cvae" and config.policy.sigma_max == 80.0 and config.policy.latent_dim == 64
    # The reference merges train_params over the top level for model_type: cvae, and decays with StepLR.
    train_cfg = config.train
    assert (train_cfg.lr, train_cfg.batch_size, train_cfg.scheduler, train_cfg.lr_step, train_cfg.lr_gamma) == (5e-6, 256, "step", 1000, 0.99)
    assert not train_cfg.warmup and train_cfg.ema_max_decay == 0.99
    assert "train_params" not in config.ignored_keys() and "save_freq" in config.ignored_keys()
    model = strnet.build_policy("navibridger_cvae")
    assert sum(p.numel() for p in model.parameters()) == 114_412_688  # the reference's count at 96 x 96, context 3
    assert "navibridger_cvae" not in strnet.list_policies()


def test_anneal_factor_is_the_reference_running_sum():
    factor, values = 0.0, []
    for _ in range(1200):
        values.append(factor)
        factor = next_anneal_factor(factor)
    assert [anneal_factor(n) for n in (0, 1, 500, 999, 1000, 1001, 1199)] == [values[n] for n in (0, 1, 500, 999, 1000, 1001, 1199)]
    assert anneal_factor(5000) == 0.1


def test_cvae_reconstruction_loss_falls(cvae_run):
    run, _ = cvae_run
    values = val_rows(run, "cvae_rec_loss")
    start, end = values[0], values[STEPS]
    print(f"cvae cvae_rec_loss: {start:.4g} -> {end:.4g} (ratio {end / start:.3f})")
    assert end < 0.5 * start, f"{start:.4g} -> {end:.4g}"
    assert math.isfinite(val_rows(run, "prior_action_mse")[STEPS])
    assert set(train_rows(run, "kl_loss")) and train_rows(run, "loss")[STEPS] > 0
    state = ckpt.load_checkpoint(run)
    assert int(state["model"]["loss_calls"]) == STEPS  # the anneal count travels with the checkpoint


def test_trained_cvae_is_the_prior_of_a_policy(cvae_run):
    run, root = cvae_run
    raw = {k[len("net."):]: v for k, v in ckpt.load_checkpoint(run)["model"].items() if k.startswith("net.")}
    # A NaviBridger policy of the same frames and trajectory length, in the reference layout.
    torch.manual_seed(0)
    small = dict(image_size=[32, 32], context_size=1, obs_encoder="efficientnet-b0")
    policy_file = strnet.save_official(strnet.build_policy("navibridger", **small), root / "navibridger.pth")
    for source in (run, ckpt.resolve_checkpoint(run), ckpt.resolve_checkpoint(run) / ckpt.MODEL_FILE):
        policy = strnet.load_official(policy_file, arch="navibridger", prior="cvae", prior_checkpoint=source, image_size=[32, 32])
        for key, value in policy.prior.module.state_dict().items():
            assert torch.equal(value, raw[key]), f"{source}: {key}"
    # The reference's {"net", "ema"} file, written from the run, loads the same raw weights.
    model = CVAEPriorModel(load_run_config(run / "config.yaml").policy)
    saved = ckpt.load_checkpoint(run)
    model.load_state_dict(saved["model"])
    reference_file = model.export_reference(root / "cvae.pth", saved["ema"], ema_updates=saved["state"]["ema_updates"])
    payload = torch.load(reference_file, weights_only=True)
    assert set(payload) == {"net", "ema"} and len(payload["ema"]["shadow_params"]) == len(list(model.net.parameters()))
    assert all(torch.equal(read_cvae_checkpoint(reference_file)[k], raw[k]) for k in raw)
    # The deployment loader takes the same keys as overrides.
    from strnet.loading import load_policy

    deployed = load_policy(policy_file, None, prior_policy="cvae", prior_checkpoint=str(run), image_size=[32, 32])
    x = torch.zeros(2, 3 * 2, 32, 32)
    torch.testing.assert_close(deployed.prior.module.decode(x, torch.ones(2, 64)), policy.prior.module.decode(x, torch.ones(2, 64)))
