"""The fast training step computes what the eager step computes (strnet.training.fast_step).

The fast kernels of the EfficientNet trunks differ from the library's only in summation order, and
channels-last only in layout, so a training step's loss and gradients agree with the eager step's to
float tolerance, and eval mode is untouched bit for bit.

STRNet's full-step gradients are compared through its trunks only: its difference convolution takes
decisions from signs (cosine similarity over one channel against its mean) and its grapher routes
gradients through an elementwise max, so float-rounding changes of the tokens move single gradient
entries by O(1). Measured on 8 random inputs at 32x32: channels-last alone (the same kernels) moves
the worst parameter's gradient by 0.7 % of its norm, the fast step by 0.3-13 %, while the loss moves
by at most 1.3e-5 (of 1.1) and the trunks' tokens and gradients by 3e-5 relative, as for NoMaD.
"""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from helpers.training import tiny_config

from strnet.models.efficientnet import EfficientNetTrunk, depthwise_conv_as_matmul, tap_index
from strnet.models.policy import build_policy_from_config
from strnet.training.config import RunConfig, TrainConfig
from strnet.training.fast_step import FastStep, apply_fast_step, eval_copy, resolve
from strnet.training.objectives import TrainingStep, build_objective

FAST = FastStep(fast_kernels=True, channels_last=True, compile=False, cpu_threads=None)
EAGER = FastStep(fast_kernels=False, channels_last=False, compile=False, cpu_threads=None)


def _config(arch: str, size: int) -> RunConfig:
    raw = tiny_config(arch, {"data_folder": "unused", "train": "unused"}, image_size=[size, size], batch_size=2)
    return RunConfig.from_mapping(raw)


def _batch(config: RunConfig, batch_size: int) -> dict[str, torch.Tensor]:
    cfg = config.policy
    width, height = cfg.image_size
    g = torch.Generator().manual_seed(1)
    return {
        "obs_image": torch.randn(batch_size, 3 * (cfg.context_size + 1), height, width, generator=g),
        "goal_image": torch.randn(batch_size, 3, height, width, generator=g),
        "actions": torch.cumsum(torch.rand(batch_size, cfg.len_traj_pred, 2, generator=g), dim=1),
        "distance": torch.randint(0, 10, (batch_size,), generator=g),
        "action_mask": torch.ones(batch_size),
    }


def _step(config: RunConfig, settings: FastStep, batch: dict[str, torch.Tensor]):
    """(loss, {parameter name: gradient}) of one training step from the seed-0 policy."""
    torch.manual_seed(0)
    policy = build_policy_from_config(config.policy)
    apply_fast_step(policy, settings)
    objective = build_objective(config)
    step = TrainingStep(policy, objective).train()
    draws = objective.draw(torch.Generator().manual_seed(0), batch["obs_image"].shape[0])
    # Goal masking on one sample of two, so both branches of the masked means run.
    draws["goal_mask"] = torch.tensor([0.0, 1.0])
    means = {k: v.mean() for k, v in objective.weights(batch, draws).items()}
    torch.manual_seed(1)  # dropout and drop-connect draw the same masks in both steps
    loss = step(batch, draws, means)["loss"]
    loss.backward()
    return loss.detach(), {name: p.grad for name, p in policy.named_parameters()}


def _assert_gradients_close(fast: dict[str, torch.Tensor], eager: dict[str, torch.Tensor], rtol: float) -> None:
    assert fast.keys() == eager.keys()
    total = torch.sqrt(sum(g.norm() ** 2 for g in eager.values() if g is not None)).item()
    for name, grad in eager.items():
        assert grad is not None and fast[name] is not None, name
        # Relative to each gradient's norm; gradients that vanish mathematically (a bias under a
        # normalisation) are float noise and only need to stay noise.
        scale = max(grad.norm().item(), 1e-6 * total)
        error = (fast[name] - grad).norm().item()
        assert error <= rtol * scale, f"{name}: gradient differs by {error:.3g} (norm {grad.norm().item():.3g})"


@pytest.mark.parametrize("arch, rtol", [("strnet", 1e-4), ("nomad", 1e-5)])
@pytest.mark.parametrize("size", [32, 96])
def test_fast_step_gives_the_eager_loss(arch, rtol, size):
    config = _config(arch, size)
    batch = _batch(config, 2)
    loss, grads = _step(config, EAGER, batch)
    fast_loss, fast_grads = _step(config, FAST, batch)
    torch.testing.assert_close(fast_loss, loss, rtol=rtol, atol=0)
    if arch == "nomad":  # STRNet: through the trunks, below
        _assert_gradients_close(fast_grads, grads, rtol=1e-4)


def _tokens_and_gradients(config: RunConfig, settings: FastStep, batch: dict[str, torch.Tensor]):
    """Observation and goal tokens of the seed-0 encoder in training mode and the gradients of a
    fixed random function of them."""
    torch.manual_seed(0)
    policy = build_policy_from_config(config.policy).train()
    apply_fast_step(policy, settings)
    encoder = policy.vision_encoder
    obs, goal = batch["obs_image"], batch["goal_image"]
    b, _, h, w = obs.shape
    torch.manual_seed(1)  # NoMaD's dropout and drop-connect draw the same masks in both runs
    tokens = torch.cat([
        encoder.encode_observations(obs.reshape(b * (encoder.context_size + 1), 3, h, w)),
        encoder.encode_goals(obs[:, -3:], goal),
    ])
    cotangent = torch.randn(tokens.shape, generator=torch.Generator().manual_seed(2))
    (tokens * cotangent).sum().backward()
    return tokens.detach(), {n: p.grad for n, p in policy.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
@pytest.mark.parametrize("size", [32, 96])
def test_fast_trunks_give_the_eager_tokens_and_gradients(arch, size):
    config = _config(arch, size)
    batch = _batch(config, 2)
    tokens, grads = _tokens_and_gradients(config, EAGER, batch)
    fast_tokens, fast_grads = _tokens_and_gradients(config, FAST, batch)
    torch.testing.assert_close(fast_tokens, tokens, rtol=1e-5, atol=1e-5 * tokens.abs().max().item())
    assert len(grads) > 400  # both trunks and their adapters
    _assert_gradients_close(fast_grads, grads, rtol=1e-4)


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_eval_mode_is_untouched(arch):
    config = _config(arch, 32)
    batch = _batch(config, 2)
    torch.manual_seed(0)
    plain = build_policy_from_config(config.policy).eval()
    torch.manual_seed(0)
    fast = build_policy_from_config(config.policy)
    apply_fast_step(fast, FastStep(fast_kernels=True, channels_last=False, compile=False, cpu_threads=None))
    twin = eval_copy(fast)
    assert not twin.training
    with torch.no_grad():
        expected = plain.encode(batch["obs_image"], batch["goal_image"])
        # Fast kernels only act in training mode ...
        torch.testing.assert_close(fast.eval().encode(batch["obs_image"], batch["goal_image"]), expected, atol=0, rtol=0)
        # ... and the validation copy of a channels-last policy is the plain policy again.
        apply_fast_step(fast, FAST)
        torch.testing.assert_close(eval_copy(fast).encode(batch["obs_image"], batch["goal_image"]), expected, atol=0, rtol=0)
    for trunk in (m for m in twin.modules() if isinstance(m, EfficientNetTrunk)):
        assert all(p.is_contiguous() for p in trunk.parameters())


@pytest.mark.parametrize(
    "size, kernel, stride, padding",
    [(1, 5, 1, (2, 2, 2, 2)), (2, 3, 1, (1, 1, 1, 1)), (3, 5, 1, (2, 2, 2, 2)), (6, 5, 1, (2, 2, 2, 2)),
     (8, 5, 2, (1, 2, 1, 2)), (6, 3, 2, (0, 1, 0, 1)), (5, 3, 1, (0, 0, 0, 0))],
)
def test_tap_matrix_depthwise_conv_is_the_padded_conv(size, kernel, stride, padding):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 4, size, size + 1, generator=g, requires_grad=True)
    weight = torch.randn(4, 1, kernel, kernel, generator=g, requires_grad=True)
    expected = F.conv2d(F.pad(x, padding), weight, stride=stride, groups=4)
    index, out_h, out_w = tap_index(size, size + 1, kernel, stride, padding, x.device)
    out = depthwise_conv_as_matmul(x, weight, index, out_h, out_w)
    torch.testing.assert_close(out, expected, rtol=1e-5, atol=1e-5)
    grad = torch.randn(expected.shape, generator=g)
    expected_grads = torch.autograd.grad(expected, (x, weight), grad)
    grads = torch.autograd.grad(out, (x, weight), grad)
    for got, want in zip(grads, expected_grads):
        torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def test_auto_settings_per_device(monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    config = TrainConfig()
    assert resolve(config, torch.device("cpu")) == FastStep(True, True, False, 1)
    assert resolve(config, torch.device("cuda")) == FastStep(False, True, True, None)
    monkeypatch.setattr("os.cpu_count", lambda: 16)
    assert resolve(config, torch.device("cpu")).cpu_threads is None
    plain = TrainConfig(fast_kernels=False, channels_last=False, compile=False, cpu_threads=2)
    assert resolve(plain, torch.device("cpu")) == FastStep(False, False, False, 2)


@pytest.mark.parametrize("key, value", [("fast_kernels", "yes"), ("channels_last", 1), ("compile", "maybe"), ("cpu_threads", 0), ("cpu_threads", True)])
def test_bad_fast_step_keys_fail_by_name(key, value):
    with pytest.raises(ValueError, match=key):
        TrainConfig(**{key: value})
