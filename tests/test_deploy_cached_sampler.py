"""The deployment sampler computes what the policy's reference sampler computes (deploy/cached_sampler.py)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from strnet.deploy.cached_sampler import CachedSampler, MatmulConv1d, matmul_unet
from helpers.deploy import tiny_policy

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module


@pytest.mark.parametrize("kernel, stride, padding", [(1, 1, 0), (3, 1, 1), (5, 1, 2), (3, 2, 1), (4, 1, 0)])
def test_matmul_conv_equals_conv1d(kernel, stride, padding):
    torch.manual_seed(0)
    conv = nn.Conv1d(12, 7, kernel, stride=stride, padding=padding)
    x = torch.randn(3, 12, 9)
    with torch.no_grad():
        torch.testing.assert_close(MatmulConv1d(conv)(x), conv(x), atol=1e-5, rtol=1e-5)


def test_matmul_conv_rejects_what_it_cannot_compute():
    with pytest.raises(ValueError, match="unsupported convolution"):
        MatmulConv1d(nn.Conv1d(4, 4, 3, groups=2))


def test_film_biases_reproduce_forward_exactly():
    unet = tiny_policy("nomad").noise_pred_net
    torch.manual_seed(1)
    x, t, cond = torch.randn(5, 8, 2), torch.full((5,), 6), torch.randn(5, 32)
    with torch.no_grad():
        biased = unet.forward_biased(x, unet.film_biases(t, cond))
        torch.testing.assert_close(biased, unet(x, t, cond), atol=0, rtol=0)


def test_matmul_unet_shares_the_parameters():
    policy = tiny_policy("strnet")
    unet = matmul_unet(policy.noise_pred_net)
    assert {id(p) for p in unet.parameters()} == {id(p) for p in policy.noise_pred_net.parameters()}
    convs = sum(type(m) is nn.Conv1d for m in policy.noise_pred_net.modules())
    assert convs > 0 and sum(isinstance(m, MatmulConv1d) for m in unet.modules()) == convs


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_cached_sampler_equals_reference_sampler(arch):
    policy = tiny_policy(arch)
    sampler = CachedSampler(policy)
    cond = torch.randn(1, policy.config.encoding_size, generator=torch.Generator().manual_seed(4))
    for num_samples in (8, 3, 8):  # a second batch size gets its own trace; the first is reused
        ours = sampler.sample(cond, num_samples, torch.Generator().manual_seed(5))
        reference = policy.sample_from_cond(cond, num_samples, torch.Generator().manual_seed(5))[0]
        assert ours.shape == (num_samples, policy.config.len_traj_pred, 2)
        torch.testing.assert_close(ours, reference, atol=1e-5, rtol=1e-5)
    assert len(sampler._graphs) == 2


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_cached_sampler_steps_match_golden_trace(golden_case, arch):
    """Teacher-forced against the reference's sampling trace (shipped golden fixture): the noise of every
    step from the trace's previous x (step 0: x_init drawn from the trace seed)."""
    policy, _, fixture = golden_case(f"{arch}_trace")
    trace = fixture.tensors
    sampler = CachedSampler(policy)
    timesteps = policy.noise_scheduler.timesteps
    cond = trace["trace.cond"][:1]
    with torch.no_grad():
        biases = sampler.unet.film_biases(timesteps, cond.expand(len(timesteps), -1))
        x = torch.randn(8, 8, 2, generator=torch.Generator().manual_seed(fixture.seed("trace")))
        for i in range(len(timesteps)):
            assert int(trace[f"trace.step{i}.t"]) == int(timesteps[i])
            eps = sampler._graph(x, [b[:1] for b in biases])(x, [b[i : i + 1] for b in biases])
            torch.testing.assert_close(eps, trace[f"trace.step{i}.eps"], atol=1e-4, rtol=1e-4)
            x = trace[f"trace.step{i}.x_prev"]


def test_cached_sampler_rejects_a_batch_of_conditions():
    policy = tiny_policy("nomad")
    with pytest.raises(ValueError, match=r"cond must be \(1, D\)"):
        CachedSampler(policy).sample(torch.zeros(2, 32), 4)
