"""Golden tests: our models compute what the reference code computes.

The compact fixtures ship with the package (`strnet/models/golden_fixtures`, rule compact-v1, see
docs/design.md "Golden fixtures"): weights and inputs are regenerated from seeds and checked against
per-key checksums, then our outputs are compared with the reference's at atol = rtol = 1e-4. The large
first-round files are an optional extra check when STRNET_FIXTURES names their folder.
"""

from __future__ import annotations

import pytest
import torch
from conftest import load_golden
from safetensors.torch import load_file

import strnet
from strnet.models import golden
from strnet.models.policy import list_policies

TOL = dict(atol=1e-4, rtol=1e-4)
SHIPPED = ["navibridger_cvae_default", "navibridger_gaussian_default", "navibridger_handcraft_default",
           "nomad_default", "nomad_trace", "strnet_default", "strnet_trace", "vint_default"]


def test_every_registered_policy_has_a_shipped_fixture():
    assert golden.fixture_names() == SHIPPED  # a missing file fails here, it is never skipped
    models = {golden.read_golden(name).model for name in SHIPPED}
    assert set(list_policies()) <= models


@pytest.mark.parametrize("name", SHIPPED)
def test_regenerated_weights_and_inputs_match_the_checksums(golden_case, name):
    policy, inputs, fixture = golden_case(name)  # load_golden_policy raises on any mismatch
    assert len(fixture.tensors["check.weight_sums"]) == len(fixture.keys)
    assert not policy.training and policy.arch == fixture.model


def test_a_wrong_regeneration_names_the_key():
    fixture = golden.read_golden("strnet_default")
    state = golden.regenerate_state_dict(fixture.keys, fixture.seed("weight"))
    state["vision_encoder.final_proj.1.weight"] = state["vision_encoder.final_proj.1.weight"] + 1e-3
    with pytest.raises(golden.GoldenMismatch, match=r"weight sum of vision_encoder\.final_proj\.1\.weight"):
        golden.check_regeneration(fixture, state, golden.regenerate_inputs(fixture))


def _heads(policy, inputs, data):
    with torch.no_grad():
        noise = policy.predict_noise(inputs["sample"], inputs["timestep"], data["output.vision_encoder"])
        distance = policy.predict_distance(data["output.vision_encoder"])
    torch.testing.assert_close(noise, data["output.noise_pred_net"], **TOL)
    torch.testing.assert_close(distance, data["output.dist_pred_net"], **TOL)


def test_strnet_encoder_matches_reference(golden_case):
    policy, inputs, fixture = golden_case("strnet_default")
    with torch.no_grad():
        cond = policy.encode(inputs["obs_img"], inputs["goal_img"])
        cond_mask0 = policy.encode(inputs["obs_img"], inputs["goal_img"], torch.zeros(2))
    torch.testing.assert_close(cond, fixture.tensors["output.vision_encoder"], **TOL)
    # Goal mask 0 computes exactly what no mask computes (the null token only replaces masked goals).
    torch.testing.assert_close(cond_mask0, cond, atol=0, rtol=0)


def test_strnet_heads_match_reference(golden_case):
    policy, inputs, fixture = golden_case("strnet_default")
    _heads(policy, inputs, fixture.tensors)


def test_strnet_goal_mask_changes_only_masked_samples(golden_case):
    policy, inputs, fixture = golden_case("strnet_default")
    reference = fixture.tensors["output.vision_encoder"]
    with torch.no_grad():
        policy.vision_encoder.goal_null_token.normal_()
        mixed = policy.encode(inputs["obs_img"], inputs["goal_img"], torch.tensor([0, 1]))
        policy.vision_encoder.goal_null_token.zero_()
    torch.testing.assert_close(mixed[0], reference[0], **TOL)
    assert (mixed[1] - reference[1]).abs().max() > 1e-3


@pytest.mark.parametrize(
    "output, mask",
    [("output.vision_encoder", "input"), ("output.vision_encoder_mask00", [0, 0]), ("output.vision_encoder_mask11", [1, 1])],
)
def test_nomad_encoder_matches_reference_under_masks(golden_case, output, mask):
    policy, inputs, fixture = golden_case("nomad_default")
    goal_mask = inputs["input_goal_mask"] if mask == "input" else torch.tensor(mask)
    with torch.no_grad():
        cond = policy.encode(inputs["obs_img"], inputs["goal_img"], goal_mask)
    torch.testing.assert_close(cond, fixture.tensors[output], **TOL)


def test_nomad_heads_match_reference(golden_case):
    policy, inputs, fixture = golden_case("nomad_default")
    _heads(policy, inputs, fixture.tensors)


def test_vint_forward_matches_reference(golden_case):
    policy, inputs, fixture = golden_case("vint_default")
    assert (policy.config.context_size, policy.config.len_traj_pred, policy.config.learn_angle) == (5, 5, True)
    with torch.no_grad():
        distance, actions = policy(inputs["obs_img"], inputs["goal_img"])
    torch.testing.assert_close(distance, fixture.tensors["output.dist_pred"], **TOL)
    torch.testing.assert_close(actions, fixture.tensors["output.action_pred"], **TOL)
    # The two samples differ by far more than the tolerance, so the inputs matter to the check.
    assert (actions[0] - actions[1]).abs().max() > 1e-2


def test_factorised_encoding_equals_encode(golden_case):
    for name in ("strnet_default", "nomad_default"):
        policy, inputs, _ = golden_case(name)
        obs, goal = inputs["obs_img"], inputs["goal_img"]
        b, _, h, w = obs.shape
        with torch.no_grad():
            tokens = policy.encode_observations(obs.reshape(-1, 3, h, w)).reshape(b, -1, policy.config.encoding_size)
            fused = policy.fuse(tokens, policy.encode_goals(obs[:, -3:], goal), torch.tensor([0, 1]))
            direct = policy.encode(obs, goal, torch.tensor([0, 1]))
        torch.testing.assert_close(fused, direct, atol=1e-6, rtol=0)


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_trace_condition_matches_reference(golden_case, arch):
    policy, inputs, fixture = golden_case(f"{arch}_trace")
    mask = inputs.get("input_goal_mask")
    with torch.no_grad():
        cond = policy.encode(inputs["obs_img"][:1], inputs["goal_img"][:1], None if mask is None else mask[:1])
    torch.testing.assert_close(cond.expand(8, -1), fixture.tensors["trace.cond"], **TOL)


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_teacher_forced_sampling_steps_match_reference(golden_case, arch):
    """Each step on its own: our eps from the trace's previous x, and the scheduler step from the trace's eps."""
    policy, _, fixture = golden_case(f"{arch}_trace")
    trace = fixture.tensors
    generator = torch.Generator().manual_seed(fixture.seed("trace"))
    x = torch.randn(8, 8, 2, generator=generator)  # x_init, drawn as the reference drew it
    for i in range(10):
        t = int(trace[f"trace.step{i}.t"])
        assert t == 9 - i
        with torch.no_grad():
            eps = policy.predict_noise(x, torch.tensor(t), trace["trace.cond"])
        torch.testing.assert_close(eps, trace[f"trace.step{i}.eps"], **TOL)
        out = policy.noise_scheduler.step(trace[f"trace.step{i}.eps"], torch.tensor(t), x, generator=generator)
        torch.testing.assert_close(out.prev_sample, trace[f"trace.step{i}.x_prev"], **TOL)
        x = trace[f"trace.step{i}.x_prev"]
    torch.testing.assert_close(policy.waypoints_from_normalized(x), trace["trace.waypoints"], **TOL)


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_sample_from_cond_reproduces_trace_from_seed(golden_case, arch):
    """Free-running: sample_from_cond draws x then the step noise from one generator, like the reference.
    The fixture was made with one thread, as the suite runs (conftest)."""
    policy, _, fixture = golden_case(f"{arch}_trace")
    trace = fixture.tensors
    generator = torch.Generator().manual_seed(fixture.seed("trace"))
    waypoints = policy.sample_from_cond(trace["trace.cond"][:1], num_samples=8, generator=generator)
    torch.testing.assert_close(waypoints[0], trace["trace.waypoints"], **TOL)


@pytest.mark.slow
def test_selftest_passes_and_catches_a_wrong_weight(golden_case):
    results = golden.selftest(load=golden_case)  # the cached policies: each fixture is loaded once per session
    assert sorted(results) == SHIPPED
    assert all(c.ok for comparisons in results.values() for c in comparisons)
    policy, inputs, fixture = golden_case("nomad_default")
    bias = policy.dist_pred_net.network[-1].bias
    with torch.no_grad():
        bias += 1e-2
        comparisons = {c.name: c for c in golden.forward_comparisons(policy, fixture, inputs)}
        bias -= 1e-2
    assert not comparisons["output.dist_pred_net"].ok and comparisons["output.vision_encoder"].ok


# ---------------------------------------------------------------------------------------------
# Optional: the large first-round files (full weights and images), when STRNET_FIXTURES names them.


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_large_fixtures_match_reference(large_fixtures_dir, arch):
    """Forward outputs, and the sampling trace teacher-forced (free-running it depends on the thread count)."""
    state, data = load_golden(large_fixtures_dir, f"{arch}_golden.safetensors")
    policy = strnet.load_official(state, arch=arch)
    mask = data.get("input.input_goal_mask")
    with torch.no_grad():
        cond = policy.encode(data["input.obs_img"], data["input.goal_img"], mask)
    torch.testing.assert_close(cond, data["output.vision_encoder"], **TOL)
    _heads(policy, {"sample": data["input.sample"], "timestep": data["input.timestep"]}, data)

    trace = load_file(str(large_fixtures_dir / f"{arch}_sample_trace.safetensors"))
    scheduler = policy.noise_scheduler
    torch.testing.assert_close(scheduler.alphas_cumprod, trace["sched.alphas_cumprod"], **TOL)
    generator = torch.Generator().manual_seed(2)
    x = torch.randn(8, 8, 2, generator=generator)
    torch.testing.assert_close(x, trace["trace.x_init"], atol=0, rtol=0)
    for i in range(10):
        t = int(trace[f"trace.step{i}.t"])
        with torch.no_grad():
            eps = policy.predict_noise(x, torch.tensor(t), trace["trace.cond"])
        torch.testing.assert_close(eps, trace[f"trace.step{i}.eps"], **TOL)
        out = scheduler.step(trace[f"trace.step{i}.eps"], torch.tensor(t), x, generator=generator)
        torch.testing.assert_close(out.pred_original_sample, trace[f"trace.step{i}.pred_x0"], atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(out.prev_sample, trace[f"trace.step{i}.x_prev"], atol=1e-5, rtol=1e-5)
        x = trace[f"trace.step{i}.x_prev"]
    torch.testing.assert_close(policy.waypoints_from_normalized(x), trace["trace.waypoints"], **TOL)
