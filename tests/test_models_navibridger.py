"""NaviBridger against the reference: the compact fixtures of all three priors (docs/design.md, "NaviBridger").

Weights and inputs are regenerated from the fixtures' seeds (rule compact-v1) and checked against their
checksums; every stored output is compared at atol = rtol = 1e-4: the encoder under three goal masks,
the distance and states heads, the UNet at non-integer times, the bridge preconditioning and denoiser,
the drifts, the per-sample training loss, each prior's sample (with the handcraft prior's draws and the
cVAE's loss) and the Heun sampling trace, teacher-forced and free-running from the trace seed.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import strnet
from strnet.models import golden
from strnet.models import navibridger as nb

PRIORS = ["gaussian", "handcraft", "cvae"]
TOL = dict(atol=1e-4, rtol=1e-4)


def _case(golden_case, prior):
    return golden_case(f"navibridger_{prior}_default")


def _assert_all_ok(comparisons):
    failed = [(c.name, c.max_abs, c.share) for c in comparisons if not c.ok]
    assert failed == [], failed


@pytest.mark.parametrize("prior", PRIORS)
def test_fixture_builds_the_reference_model(golden_case, prior):
    policy, inputs, fixture = _case(golden_case, prior)
    assert policy.arch == "navibridger" and policy.prior.name == prior and fixture.metadata["prior"] == prior
    assert not policy.training
    # The policy's state dict is the reference's 651 keys (unused _fc / sa_layer kept aside) for every prior.
    from strnet.models.official import official_state_dict

    written = official_state_dict(policy)
    assert [k for k, _, _ in fixture.keys] == list(written)
    assert int(fixture.tensors["trace.nfe"]) == policy.nfe == 29


@pytest.mark.parametrize("prior", PRIORS)
def test_forward_outputs_match_reference(golden_case, prior):
    """Encoder (masks [0,1], [0,0], [1,1]), heads, UNet, denoiser internals, drift, loss, prior, cVAE loss."""
    policy, inputs, fixture = _case(golden_case, prior)
    comparisons = golden.forward_comparisons(policy, fixture, inputs)
    names = {c.name for c in comparisons}
    assert {"output.vision_encoder_mask11", "output.states_pred_net.coords", "output.denoise.c_out", "output.drift.ode",
            "output.loss.mse"} <= names
    if prior != "gaussian":
        assert "output.prior" in names
    _assert_all_ok(comparisons)


@pytest.mark.parametrize("prior", PRIORS)
def test_teacher_forced_bridge_trace_matches_reference(golden_case, prior):
    policy, inputs, fixture = _case(golden_case, prior)
    comparisons = golden.bridge_trace_comparisons(policy, fixture, inputs)
    assert sum(c.name.endswith(".model_output") for c in comparisons) == policy.nfe
    _assert_all_ok(comparisons)


@pytest.mark.parametrize("prior", PRIORS)
def test_free_running_sampler_reproduces_trace_from_seed(golden_case, prior):
    """Prior then sampler from one generator (and numpy's legacy one for handcraft), as the reference drew them."""
    policy, inputs, fixture = _case(golden_case, prior)
    comparisons = golden.bridge_free_running(policy, fixture, inputs)
    assert len([c for c in comparisons if c.name.endswith("x_next")]) == 10
    _assert_all_ok(comparisons)


def test_handcraft_draws_cover_every_class_and_both_parabola_branches(golden_case):
    policy, inputs, fixture = _case(golden_case, "handcraft")
    _, record = golden._handcraft_prior(policy, inputs)
    assert set(record["category"].tolist()) == set(range(5))
    torch.testing.assert_close(torch.as_tensor(record["category"]), fixture.tensors["output.handcraft.category"], atol=0, rtol=0)
    # Reference defect kept: the origin is the first of the L points, so the first delta is (0, 0) and
    # normalises to (-1/3, 0) with the default action stats.
    prior = golden._handcraft_prior(policy, inputs)[0]
    torch.testing.assert_close(prior[:, 0], torch.tensor([-1 / 3, 0.0]).expand(16, 2), atol=1e-6, rtol=0)


def test_sample_from_cond_is_the_traced_sampler(golden_case):
    """The public sampler (cond repeated per sample, prior, Heun) gives the trace's waypoints."""
    policy, inputs, fixture = _case(golden_case, "gaussian")
    s = int(inputs["trace.samples_per_input"])
    generator = torch.Generator().manual_seed(fixture.seed("trace"))
    waypoints = policy.sample_from_cond(fixture.tensors["output.vision_encoder"], num_samples=s, generator=generator)
    torch.testing.assert_close(waypoints.reshape(-1, 8, 2), fixture.tensors["trace.waypoints"], **TOL)


def test_cvae_prior_needs_the_observations(golden_case):
    policy, inputs, fixture = _case(golden_case, "cvae")
    with pytest.raises(ValueError, match="pass obs_img"):
        policy.sample_from_cond(fixture.tensors["output.vision_encoder"], num_samples=2)


def test_bridge_formulas_by_hand():
    sigma = torch.tensor([0.0, 10.0])
    c_skip, c_out, c_in = nb.bridge_scalings(sigma, 10.0, 0.5)
    # sigma = 0: A = s_d^2, the denoiser returns its input. sigma = T: A = s_d^2 again, no skip, c_out = s_d^2 c_in.
    torch.testing.assert_close(c_skip, torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(c_out, torch.tensor([0.0, 0.5]))
    torch.testing.assert_close(c_in, torch.tensor([2.0, 2.0]))
    torch.testing.assert_close(nb.loss_weights(torch.tensor([0.0, 2.0]), 0.5), torch.tensor([0.0, 4.25]))
    x0, x_T, noise = torch.zeros(2, 8, 2), torch.ones(2, 8, 2), torch.zeros(2, 8, 2)
    torch.testing.assert_close(nb.bridge_sample(x0, x_T, torch.tensor([5.0, 20.0]), noise, 10.0)[:, 0, 0], torch.tensor([0.25, 1.0]))
    sigmas = nb.karras_sigmas(10, 0.002, 10.0, 7.0)
    assert sigmas.shape == (11,) and sigmas[-1] == 0 and abs(float(sigmas[0]) - 9.9999) < 1e-5
    assert abs(float(sigmas[-2]) - 0.002) < 1e-8 and bool((sigmas[1:] < sigmas[:-1]).all())


def test_handcraft_prior_without_numpy_generator_is_seeded_from_torch():
    policy = strnet.build_policy("navibridger", prior_policy="handcraft", image_size=[48, 40]).eval()
    probs = torch.softmax(torch.randn(4, 5, generator=torch.Generator().manual_seed(0)), -1)
    coords = torch.randn(4, 8, 2, generator=torch.Generator().manual_seed(1))
    a = policy.prior.from_states(probs, coords, torch.Generator().manual_seed(3), None)
    b = policy.prior.from_states(probs, coords, torch.Generator().manual_seed(3), None)
    c = policy.prior.from_states(probs, coords, torch.Generator().manual_seed(3), np.random.RandomState(0))
    torch.testing.assert_close(a, b, atol=0, rtol=0)
    assert a.shape == (4, 8, 2) and not torch.equal(a, c)


def test_parameter_counts_equal_the_reference():
    from strnet.models.commands import parameter_counts

    counts = parameter_counts(strnet.build_policy("navibridger"))
    # The reference at the default config: 19,067,520 in the file, 15,715,760 used; states head 17,845.
    assert (counts["reference"], counts["total"], counts["states_head"]) == (19_067_520, 15_715_760, 17_845)
    assert counts["prior_network"] == 0


def test_sigma_zero_is_finite_with_denormals_flushed():
    """The trainer flushes denormals on CPU; sigma = 0 (drawn in training, weight 0) must stay finite."""
    policy = strnet.build_policy("navibridger", image_size=[48, 40]).eval()
    torch.set_flush_denormal(True)
    try:
        time = nb.network_time(torch.tensor([0.0, 1.0]))
        terms = policy.bridge_losses(torch.zeros(2, 8, 2), torch.tensor([0.0, 3.0]), torch.randn(2, 8, 2), torch.randn(2, 8, 2),
                                     torch.randn(2, 256))
    finally:
        torch.set_flush_denormal(False)
    torch.testing.assert_close(time, torch.tensor([-25333.256, 0.0]))
    assert all(torch.isfinite(v).all() for v in terms.values()) and float(terms["mse"][0]) == 0.0
