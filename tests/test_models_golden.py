"""Golden tests: our models compute what the reference code computes (shared/fixtures)."""

from __future__ import annotations

import pytest
import torch
from conftest import DEFAULT_THREADS, load_golden
from safetensors.torch import load_file

import strnet
from strnet.models import diffusion

TOL = dict(atol=1e-4, rtol=1e-4)


@pytest.fixture(scope="module")
def strnet_golden(fixtures_dir):
    state, data = load_golden(fixtures_dir, "strnet_golden.safetensors")
    return strnet.load_official(state, arch="strnet"), data


@pytest.fixture(scope="module")
def nomad_golden(fixtures_dir):
    state, data = load_golden(fixtures_dir, "nomad_golden.safetensors")
    return strnet.load_official(state, arch="nomad"), data


def _check_heads(policy, data):
    with torch.no_grad():
        noise = policy.predict_noise(data["input.sample"], data["input.timestep"], data["output.vision_encoder"])
        distance = policy.predict_distance(data["output.vision_encoder"])
    torch.testing.assert_close(noise, data["output.noise_pred_net"], **TOL)
    torch.testing.assert_close(distance, data["output.dist_pred_net"], **TOL)


def test_strnet_encoder_matches_reference(strnet_golden):
    policy, data = strnet_golden
    with torch.no_grad():
        cond = policy.encode(data["input.obs_img"], data["input.goal_img"])
        cond_mask0 = policy.encode(data["input.obs_img"], data["input.goal_img"], torch.zeros(2))
    torch.testing.assert_close(cond, data["output.vision_encoder"], **TOL)
    # Goal mask 0 computes exactly what no mask computes (the null token only replaces masked goals).
    torch.testing.assert_close(cond_mask0, cond, atol=0, rtol=0)


def test_strnet_heads_match_reference(strnet_golden):
    _check_heads(*strnet_golden)


def test_strnet_goal_mask_changes_only_masked_samples(strnet_golden):
    policy, data = strnet_golden
    with torch.no_grad():
        policy.vision_encoder.goal_null_token.normal_()
        mixed = policy.encode(data["input.obs_img"], data["input.goal_img"], torch.tensor([0, 1]))
        policy.vision_encoder.goal_null_token.zero_()
    torch.testing.assert_close(mixed[0], data["output.vision_encoder"][0], **TOL)
    assert (mixed[1] - data["output.vision_encoder"][1]).abs().max() > 1e-3


@pytest.mark.parametrize(
    "output, mask",
    [("output.vision_encoder", "input"), ("output.vision_encoder_mask00", [0, 0]), ("output.vision_encoder_mask11", [1, 1])],
)
def test_nomad_encoder_matches_reference_under_masks(nomad_golden, output, mask):
    policy, data = nomad_golden
    goal_mask = data["input.input_goal_mask"] if mask == "input" else torch.tensor(mask)
    with torch.no_grad():
        cond = policy.encode(data["input.obs_img"], data["input.goal_img"], goal_mask)
    torch.testing.assert_close(cond, data[output], **TOL)


def test_nomad_heads_match_reference(nomad_golden):
    _check_heads(*nomad_golden)


def test_factorised_encoding_equals_encode(strnet_golden, nomad_golden):
    for policy, data in (strnet_golden, nomad_golden):
        obs, goal = data["input.obs_img"], data["input.goal_img"]
        b, _, h, w = obs.shape
        with torch.no_grad():
            tokens = policy.encode_observations(obs.reshape(-1, 3, h, w)).reshape(b, -1, policy.config.encoding_size)
            fused = policy.fuse(tokens, policy.encode_goals(obs[:, -3:], goal), torch.tensor([0, 1]))
            direct = policy.encode(obs, goal, torch.tensor([0, 1]))
        torch.testing.assert_close(fused, direct, atol=1e-6, rtol=0)


@pytest.fixture()
def default_threads():
    """The fixture's sampling run was made with torch's default CPU threads. At t = 9 the sampler's
    x0 estimate divides the noise prediction by sqrt(alphas_cumprod[9]) ~ 1/300, so a 1e-6 change in
    the UNet's summation order (another thread count) moves pred_x0 by ~3e-4; the teacher-forced test
    below checks every step independently of that amplification."""
    previous = torch.get_num_threads()
    torch.set_num_threads(DEFAULT_THREADS)
    yield
    torch.set_num_threads(previous)


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_teacher_forced_sampling_steps_match_reference(fixtures_dir, arch, strnet_golden, nomad_golden):
    """Each step on its own: our eps from the trace's x, and the scheduler step from the trace's eps."""
    policy = {"strnet": strnet_golden, "nomad": nomad_golden}[arch][0]
    trace = load_file(str(fixtures_dir / f"{arch}_sample_trace.safetensors"))
    scheduler = policy.noise_scheduler
    generator = torch.Generator().manual_seed(2)
    torch.randn(8, 8, 2, generator=generator)  # x_init, as the reference drew it
    x = trace["trace.x_init"]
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


@pytest.mark.parametrize("arch", ["strnet", "nomad"])
def test_sampling_trace_matches_reference(fixtures_dir, arch, strnet_golden, nomad_golden, default_threads):
    policy = {"strnet": strnet_golden, "nomad": nomad_golden}[arch][0]
    trace = load_file(str(fixtures_dir / f"{arch}_sample_trace.safetensors"))
    scheduler = policy.noise_scheduler
    torch.testing.assert_close(scheduler.betas, trace["sched.betas"], **TOL)
    torch.testing.assert_close(scheduler.alphas_cumprod, trace["sched.alphas_cumprod"], **TOL)
    assert scheduler.timesteps.tolist() == trace["sched.timesteps"].tolist()

    generator = torch.Generator().manual_seed(2)
    x = torch.randn(8, 8, 2, generator=generator)
    torch.testing.assert_close(x, trace["trace.x_init"], atol=0, rtol=0)
    steps = {}

    def record(t, out):
        steps[t] = out

    # The step noise the sampler draws must be the trace's: peek at it with a copy of the generator.
    noises = {}
    peek = torch.Generator()

    def noise_fn(sample, t, cond):
        peek.set_state(generator.get_state())
        noises[int(t)] = torch.randn(sample.shape, generator=peek)
        return policy.predict_noise(sample, t, cond)

    with torch.no_grad():
        final = diffusion.ddpm_sample(noise_fn, trace["trace.cond"], x, scheduler, generator, on_step=record)
        waypoints = policy.waypoints_from_normalized(final)
    for i in range(10):
        t = int(trace[f"trace.step{i}.t"])
        torch.testing.assert_close(steps[t]["eps"], trace[f"trace.step{i}.eps"], **TOL)
        torch.testing.assert_close(steps[t]["x_prev"], trace[f"trace.step{i}.x_prev"], **TOL)
        torch.testing.assert_close(steps[t]["pred_x0"], trace[f"trace.step{i}.pred_x0"], **TOL)
        if t > 0:
            torch.testing.assert_close(noises[t], trace[f"trace.step{i}.noise"], atol=0, rtol=0)
    torch.testing.assert_close(waypoints, trace["trace.waypoints"], **TOL)


def test_sample_actions_reproduces_trace_from_seed(fixtures_dir, nomad_golden, default_threads):
    """sample_from_cond draws x then the step noise from one generator, like the reference."""
    policy, _ = nomad_golden
    trace = load_file(str(fixtures_dir / "nomad_sample_trace.safetensors"))
    waypoints = policy.sample_from_cond(trace["trace.cond"][:1], num_samples=8, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(waypoints[0], trace["trace.waypoints"], **TOL)
