"""ONNX export: every graph matches PyTorch at atol 1e-4 with a dynamic batch; the onnxruntime backend."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from strnet.deploy.backend import TorchBackend, load_policy
from strnet.deploy.navigator import Navigator, NavigatorConfig
from strnet.deploy.onnx_backend import OnnxBackend
from strnet.deploy.onnx_export import example_inputs
from strnet.deploy.topomap import Topomap
from test_deploy_support import frames, one_thread, save_checkpoint  # noqa: F401 (autouse fixture)

# STRNet at its real token size (D = 256 = 16 x 16) with a small UNet, so the graph blocks are the paper's.
CONFIG = dict(encoding_size=256, down_dims=[16, 32], image_size=[32, 32], context_size=2)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    import strnet
    from strnet.cli import main

    root = tmp_path_factory.mktemp("onnx")
    torch.manual_seed(1)
    checkpoint = save_checkpoint(strnet.build_policy("strnet", **CONFIG).eval(), root / "ckpt")
    assert main(["export", "onnx", str(checkpoint), str(root / "graphs"), "--no-optimize"]) == 0
    return load_policy(checkpoint), OnnxBackend(root / "graphs")


def test_every_graph_matches_torch(exported):
    policy, backend = exported
    calls = {
        "obs_trunk": policy.encode_observations, "goal_trunk": policy.encode_goals, "fusion": policy.fuse,
        "noise_predictor": policy.predict_noise, "distance_head": policy.predict_distance,
        "film_biases": lambda t, cond: policy.noise_pred_net.film_biases(t, cond),
        "noise_predictor_biased": lambda sample, *biases: policy.noise_pred_net.forward_biased(sample, list(biases)),
    }
    assert set(backend.sessions) == set(calls)
    for batch in (1, 3):  # exported with batch 2: the batch axis is dynamic
        for name, inputs in example_inputs(policy, batch).items():
            with torch.no_grad():
                expected = calls[name](*inputs.values())
            expected = [e.numpy() for e in expected] if isinstance(expected, list) else [expected.numpy()]
            got = backend.sessions[name].run(None, {k: v.numpy() for k, v in inputs.items()})
            assert len(got) == len(expected), name
            for g, e in zip(got, expected):
                assert g.shape == e.shape, name
                np.testing.assert_allclose(g, e, atol=1e-4, err_msg=name)


def test_numpy_ddpm_sampler_matches_torch(exported):
    policy, backend = exported
    cond = torch.randn(1, 256, generator=torch.Generator().manual_seed(3))
    expected = policy.sample_from_cond(cond, 4, torch.Generator().manual_seed(5))[0].numpy()
    # Feed the onnxruntime sampler the same noise draws as PyTorch's (x_T, then one per step t > 0).
    for sample in (backend.sample, backend.sample_reference):  # FiLM graphs, and the per-trajectory noise predictor
        noise_generator = torch.Generator().manual_seed(5)
        got = sample(cond.numpy(), 4, lambda shape: torch.randn(shape, generator=noise_generator).numpy())
        np.testing.assert_allclose(got, expected, atol=1e-4)


def test_folder_without_film_graphs_samples_the_reference_way(exported):
    _, backend = exported
    older = copy.copy(backend)  # an export from before the FiLM graphs existed
    older.sessions = {k: v for k, v in backend.sessions.items() if k not in ("film_biases", "noise_predictor_biased")}
    cond = np.random.default_rng(0).standard_normal((1, 256)).astype(np.float32)
    got = older.sample(cond, 3, np.random.default_rng(1))
    np.testing.assert_array_equal(got, backend.sample_reference(cond, 3, np.random.default_rng(1)))


def test_onnx_navigator_localises_like_torch(exported):
    policy, backend = exported
    topomap = Topomap.from_frames(frames(5, seed=2))
    decisions = {}
    for name, b in (("torch", TorchBackend(policy)), ("onnx", backend)):
        navigator = Navigator(b, NavigatorConfig(radius=2, pad_context=True), seed=0)
        navigator.reset(topomap, start_node=2)
        decisions[name] = [navigator.step(f) for f in frames(3, seed=1)]
    for a, b in zip(decisions["torch"], decisions["onnx"]):
        assert (a.closest_node, a.subgoal, a.window) == (b.closest_node, b.subgoal, b.window)
        np.testing.assert_allclose(a.distances, b.distances, atol=1e-4)
        assert b.trajectories.shape == (8, 8, 2) and np.isfinite(b.trajectories).all()
