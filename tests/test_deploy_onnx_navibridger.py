"""NaviBridger's ONNX export and the onnxruntime backend's bridge sampler, for every prior.

Every exported graph (encoder parts, the preconditioned bridge denoiser and its FiLM split, the states head, the
cVAE decoder's two parts) matches PyTorch at atol 1e-4 with a dynamic batch; the NumPy Heun sampler over the
graphs, fed PyTorch's draws in PyTorch's order (the prior's, then one normal tensor per step), gives the torch
policy's and CachedBridgeSampler's trajectories at atol 1e-4; a Navigator over the ONNX folder decides what one
over the torch policy decides. The fast tests check the NumPy sampler and the shared handcraft rule without ONNX.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

import strnet
from strnet.deploy.backend import TorchBackend
from strnet.deploy.cached_sampler import BiasedBridgeDenoiser, CachedBridgeSampler
from strnet.deploy.navigator import Navigator, NavigatorConfig
from strnet.deploy.onnx_backend import Draws, OnnxBackend, bridge_sigmas_evaluated, heun_bridge
from strnet.deploy.onnx_export import example_inputs
from strnet.models import navibridger as nb


pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module

SMALL = dict(image_size=[32, 32], context_size=2, obs_encoder="convnet-small", down_dims=[16, 32], encoding_size=64,
             mha_num_attention_heads=2, mha_num_attention_layers=1)
PRIORS = ["gaussian", "handcraft", "cvae"]
PRIOR_GRAPHS = {"gaussian": set(), "handcraft": {"states_head"}, "cvae": {"cvae_frames", "cvae_decoder"}}
ENCODER = {"obs_trunk", "goal_trunk", "fusion", "distance_head"}
BRIDGE = {"bridge_denoiser", "bridge_film_biases", "bridge_denoiser_biased"}


class TorchDraws:
    """The onnxruntime backend's draws taken from a torch generator exactly as the torch samplers take them:
    normal tensors by torch.randn, the handcraft class by torch.multinomial, numpy's legacy generator seeded by
    torch.randint (HandcraftPrior.from_states without `rng`)."""

    def __init__(self, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(seed)

    def normal(self, shape):
        return torch.randn(shape, generator=self.generator).numpy()

    def category(self, probs):
        return int(torch.multinomial(torch.from_numpy(np.asarray(probs, dtype=np.float32)), 1, generator=self.generator).item())

    def legacy_rng(self):
        return np.random.RandomState(int(torch.randint(0, 2**31 - 1, (1,), generator=self.generator)))


def small_policy(prior: str):
    torch.manual_seed(0)
    return strnet.build_policy("navibridger", prior_policy=prior, **SMALL).eval()


def inputs(seed: int = 4):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, 64, generator=g), torch.randn(1, 9, 32, 32, generator=g)


# ---------------------------------------------------------------------------------------------
# Fast: the NumPy sampler and the handcraft rule against PyTorch, no ONNX


@pytest.mark.parametrize("churn", [0.33, 0.0])
def test_numpy_heun_bridge_equals_torch_sampler(churn):
    """heun_bridge with the torch denoiser and torch's noise draws computes heun_bridge_sample's trajectory."""
    policy = small_policy("gaussian")
    cond, _ = inputs()
    x_T = torch.randn(3, 8, 2, generator=torch.Generator().manual_seed(1)) * 2
    cond3 = cond.expand(3, -1)
    with torch.no_grad():
        expected = nb.heun_bridge_sample(policy.clamped_denoiser(cond3), x_T, policy.sigmas, 10.0, churn, 1.0,
                                         torch.Generator().manual_seed(2))
    calls = []

    def denoiser(x, sigma):
        calls.append(float(sigma))
        with torch.no_grad():
            return policy.clamped_denoiser(cond3)(torch.from_numpy(x), torch.full((3,), float(sigma))).numpy()

    g = torch.Generator().manual_seed(2)
    got = heun_bridge(denoiser, x_T.numpy(), policy.sigmas.numpy(), 10.0, churn, 1.0, lambda s: torch.randn(s, generator=g).numpy())
    np.testing.assert_allclose(got, expected.numpy(), atol=1e-5)
    evaluated = bridge_sigmas_evaluated(policy.sigmas.numpy(), churn)
    assert set(calls) == {float(s) for s in evaluated}  # the FiLM cache covers every evaluation, by exact value
    assert len(calls) == (3 if churn else 2) * 10 - 1  # the reference's NFE: 29 with churn, 19 without
    if churn:
        np.testing.assert_array_equal(evaluated, policy.sampler_sigmas().numpy())  # the same float32 values as torch's


def test_handcraft_rule_is_shared_by_torch_and_numpy():
    """The onnxruntime backend's handcraft prior (HandcraftRule with any draws) equals the torch prior given the same
    draws; numpy's own draws give a proper categorical (the exponential race)."""
    policy = small_policy("handcraft")
    probs = torch.softmax(torch.randn(6, 5, generator=torch.Generator().manual_seed(0)) * 2, -1)
    coords = torch.randn(6, 8, 2, generator=torch.Generator().manual_seed(1))
    expected = policy.prior.from_states(probs, coords, torch.Generator().manual_seed(3), None)
    draws = TorchDraws(3)
    rng = draws.legacy_rng()
    got = policy.prior.rule.sample(probs.numpy(), coords.numpy(), draws.category, rng)
    np.testing.assert_array_equal(got, expected.numpy())
    one = Draws(np.random.default_rng(0))
    frequencies = np.bincount([one.category(np.array([0.1, 0.6, 0.3], dtype=np.float32)) for _ in range(4000)], minlength=3) / 4000
    np.testing.assert_allclose(frequencies, [0.1, 0.6, 0.3], atol=0.03)


def test_each_prior_declares_its_graphs():
    for prior in PRIORS:
        assert set(small_policy(prior).capabilities.export_graphs) == ENCODER | BRIDGE | PRIOR_GRAPHS[prior]
    cvae_run = strnet.build_policy("navibridger_cvae", **SMALL)
    assert cvae_run.capabilities.export_graphs == ()
    from strnet.deploy.onnx_export import export_onnx

    with pytest.raises(ValueError, match="navibridger_cvae model has no ONNX graphs.*not a navigation policy"):
        export_onnx(cvae_run, "/nonexistent/never-written")


# ---------------------------------------------------------------------------------------------
# The exports (about 40 s each on a loaded 2-core machine): slow


def save_run(policy, run_dir):
    """A strnet training checkpoint of the policy (the convnet-small trunk has no reference layout)."""
    import yaml

    from strnet.training import checkpoint as ckpt

    config = policy.config.to_dict()
    ckpt.save_checkpoint(run_dir, 0, policy.state_dict(), None, {}, yaml.safe_dump(config), config)
    return run_dir


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """{prior: (policy as loaded back, OnnxBackend)}: each exported by the CLI from a training run folder (the cvae
    prior from its own checkpoint file, named by the policy config's prior_checkpoint)."""
    from strnet.cli import main
    from strnet.loading import load_policy

    out = {}
    for prior in PRIORS:
        root = tmp_path_factory.mktemp(f"nb_{prior}")
        policy = small_policy(prior)
        if prior == "cvae":
            policy.prior.module.decoder.model[-1].bias.data.normal_(0, 0.5, generator=torch.Generator().manual_seed(9))
            policy.config.prior_checkpoint = str(nb.save_cvae_checkpoint(policy.prior.module, root / "cvae.pth"))
        checkpoint = save_run(policy, root / "run")
        assert main(["export", "onnx", str(checkpoint), str(root / "graphs"), "--no-optimize"]) == 0
        loaded = load_policy(checkpoint)
        if prior == "cvae":  # the prior came back from its own file
            torch.testing.assert_close(loaded.prior.module.state_dict(), policy.prior.module.state_dict(), atol=0, rtol=0)
        out[prior] = (loaded, OnnxBackend(root / "graphs"))
    return out


def _torch_calls(policy):
    calls = {
        "obs_trunk": policy.encode_observations, "goal_trunk": policy.encode_goals, "fusion": policy.fuse,
        "distance_head": policy.predict_distance,
        "bridge_denoiser": lambda x, sigma, cond: policy.denoise(x, sigma, cond)[1],
        "bridge_film_biases": lambda sigma, cond: policy.noise_pred_net.film_biases(nb.network_time(sigma), cond),
        "bridge_denoiser_biased": lambda x, sigma, *biases: BiasedBridgeDenoiser(policy.noise_pred_net, 10.0, 0.5)(x, sigma, list(biases)),
        "states_head": lambda cond: list(policy.predict_states(cond)),
    }
    if policy.prior.module is not None:
        calls["cvae_frames"] = policy.prior.module.frame_features
        calls["cvae_decoder"] = policy.prior.module.decode_features
    return calls


@pytest.mark.slow
@pytest.mark.parametrize("prior", PRIORS)
def test_every_graph_matches_torch(exports, prior):
    policy, backend = exports[prior]
    assert set(backend.sessions) == ENCODER | BRIDGE | PRIOR_GRAPHS[prior]
    assert backend.metadata["prior_policy"] == prior and backend.sampling_reads_frames == (prior == "cvae")
    np.testing.assert_array_equal(np.asarray(backend.metadata["sigmas"], dtype=np.float32), policy.sigmas.numpy())
    from strnet.deploy.onnx_export import DYNAMIC_AXES

    for name, session in backend.sessions.items():  # a named batch axis on every input and output (the biases aside)
        for value in (*session.get_inputs(), *session.get_outputs()):
            if not (name == "bridge_denoiser_biased" and value.name.startswith("bias_")):
                assert value.shape[0] == DYNAMIC_AXES[name], (name, value.name, value.shape)
    calls = _torch_calls(policy)
    for batch in (1, 3):  # exported with batch 2: the batch axis is dynamic
        for name, graph_inputs in example_inputs(policy, batch).items():
            with torch.no_grad():
                expected = calls[name](*graph_inputs.values())
            expected = [e.numpy() for e in expected] if isinstance(expected, (list, tuple)) else [expected.numpy()]
            got = backend.sessions[name].run(None, {k: v.numpy() for k, v in graph_inputs.items()})
            assert len(got) == len(expected), name
            for g, e in zip(got, expected):
                assert g.shape == e.shape, name
                np.testing.assert_allclose(g, e, atol=1e-4, err_msg=f"{prior} {name} batch {batch}")
    if prior == "cvae":  # the two parts compose to the decoder
        frames, latent = torch.randn(1, 9, 32, 32), torch.randn(4, 64)
        features = backend.run("cvae_frames", obs_img=frames.numpy())
        got = backend.run("cvae_decoder", frame_features=np.repeat(features, 4, axis=0), latent=latent.numpy())
        with torch.no_grad():
            np.testing.assert_allclose(got, policy.prior.module.decode(frames.expand(4, -1, -1, -1), latent).numpy(), atol=1e-4)


@pytest.mark.slow
@pytest.mark.parametrize("prior", PRIORS)
def test_onnx_bridge_sampler_matches_torch(exports, prior):
    """Same draws -> the torch policy's sampler, CachedBridgeSampler, and both ONNX samplers (FiLM graphs, and the
    per-sample denoiser graph) agree at atol 1e-4."""
    policy, backend = exports[prior]
    cond, frames = inputs()
    sampler = CachedBridgeSampler(policy)
    for num_samples in (4, 1):
        reference = policy.sample_from_cond(cond, num_samples, torch.Generator().manual_seed(5), obs_img=frames)[0].numpy()
        cached = sampler.sample(cond, num_samples, torch.Generator().manual_seed(5), obs_img=frames).numpy()
        np.testing.assert_allclose(cached, reference, atol=1e-5)
        for sample in (backend.sample, backend.sample_reference):
            got = sample(cond.numpy(), num_samples, TorchDraws(5), obs_img=frames.numpy())
            assert got.shape == (num_samples, 8, 2)
            np.testing.assert_allclose(got, reference, atol=1e-4, err_msg=f"{prior} {sample.__name__}")
    # numpy's own generator: seeded and repeatable, different seeds differ
    a = backend.sample(cond.numpy(), 3, np.random.default_rng(1), obs_img=frames.numpy())
    np.testing.assert_array_equal(a, backend.sample(cond.numpy(), 3, np.random.default_rng(1), obs_img=frames.numpy()))
    assert np.isfinite(a).all() and not np.allclose(a, backend.sample(cond.numpy(), 3, np.random.default_rng(2), obs_img=frames.numpy()))


@pytest.mark.slow
def test_cvae_export_reads_the_frames_and_says_so(exports):
    _, backend = exports["cvae"]
    cond, frames = inputs()
    with pytest.raises(ValueError, match="samples its cvae prior from the context frames"):
        backend.sample(cond.numpy(), 2, np.random.default_rng(0))
    a = backend.sample(cond.numpy(), 2, TorchDraws(1), obs_img=frames.numpy())
    assert not np.allclose(a, backend.sample(cond.numpy(), 2, TorchDraws(1), obs_img=frames.numpy() + 1))
    _, handcraft = exports["handcraft"]
    with pytest.raises(ValueError, match="handcraft prior draws a class"):
        handcraft.sample(cond.numpy(), 2, lambda shape: np.zeros(shape, np.float32))


@pytest.mark.slow
@pytest.mark.parametrize("prior", ["cvae", "handcraft"])
def test_onnx_navigator_decides_like_torch(exports, prior, monkeypatch):
    """A Navigator over the ONNX folder, drawing what the torch one draws, takes the same decisions: cached frame
    features, the context frames handed to the cvae prior, the cached samplers on both sides."""
    policy, backend = exports[prior]
    rng = np.random.default_rng(3)
    camera = [rng.integers(0, 255, (40, 40, 3), dtype=np.uint8) for _ in range(5)]
    goal = rng.integers(0, 255, (40, 40, 3), dtype=np.uint8)
    monkeypatch.setattr(backend, "make_generator", lambda seed: TorchDraws(seed))
    decisions = {}
    for name, b in (("torch", TorchBackend(policy)), ("onnx", backend)):
        navigator = Navigator(b, NavigatorConfig(num_samples=3), seed=7)
        navigator.reset(goal)
        decisions[name] = [d for d in (navigator.step(frame) for frame in camera) if d.ready]
    assert len(decisions["onnx"]) == 3
    for a, b in zip(decisions["torch"], decisions["onnx"]):
        np.testing.assert_allclose(b.distances, a.distances, atol=1e-4)
        np.testing.assert_allclose(b.trajectories, a.trajectories, atol=1e-4)
        np.testing.assert_allclose(b.waypoint, a.waypoint, atol=1e-4)
