"""ONNX export: every graph matches PyTorch at atol 1e-4 with a dynamic batch; the onnxruntime backend."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from strnet.deploy.backend import TorchBackend
from strnet.deploy.navigator import Navigator, NavigatorConfig
from strnet.deploy.onnx_backend import OnnxBackend
from strnet.deploy.onnx_export import example_inputs
from strnet.deploy.topomap import Topomap
from strnet.loading import load_policy

from helpers.deploy import frames, save_checkpoint

pytestmark = pytest.mark.usefixtures("one_thread")  # conftest.py: torch on one thread in this module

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


@pytest.mark.slow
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


@pytest.mark.slow  # the module's export fixture took 131 s in the fast selection (2 workers, load ~3)
def test_numpy_ddpm_sampler_matches_torch(exported):
    policy, backend = exported
    cond = torch.randn(1, 256, generator=torch.Generator().manual_seed(3))
    expected = policy.sample_from_cond(cond, 4, torch.Generator().manual_seed(5))[0].numpy()
    # Feed the onnxruntime sampler the same noise draws as PyTorch's (x_T, then one per step t > 0).
    for sample in (backend.sample, backend.sample_reference):  # FiLM graphs, and the per-trajectory noise predictor
        noise_generator = torch.Generator().manual_seed(5)
        got = sample(cond.numpy(), 4, lambda shape: torch.randn(shape, generator=noise_generator).numpy())
        np.testing.assert_allclose(got, expected, atol=1e-4)


@pytest.mark.slow  # the module's export fixture took 131 s in the fast selection (2 workers, load ~3)
def test_folder_without_film_graphs_samples_the_reference_way(exported):
    _, backend = exported
    older = copy.copy(backend)  # an export from before the FiLM graphs existed
    older.sessions = {k: v for k, v in backend.sessions.items() if k not in ("film_biases", "noise_predictor_biased")}
    cond = np.random.default_rng(0).standard_normal((1, 256)).astype(np.float32)
    got = older.sample(cond, 3, np.random.default_rng(1))
    np.testing.assert_array_equal(got, backend.sample_reference(cond, 3, np.random.default_rng(1)))


@pytest.mark.slow  # the module's export fixture took 131 s in the fast selection (2 workers, load ~3)
def test_onnx_navigator_localises_like_torch(exported):
    """Same windows and distances over a topomap. The closest node is given (the oracle localisation):
    this untrained policy predicts the same distance for every node to 6 decimals, so an arg-min would
    compare float noise, and one flipped tie would move every later window."""
    policy, backend = exported
    topomap = Topomap.from_frames(frames(5, seed=2))
    decisions = {}
    for name, b in (("torch", TorchBackend(policy)), ("onnx", backend)):
        navigator = Navigator(b, NavigatorConfig(radius=2, pad_context=True), seed=0)
        navigator.reset(topomap, start_node=2)
        decisions[name] = [navigator.step(f, closest_node=k) for k, f in zip((2, 3, 4), frames(3, seed=1))]
    for a, b in zip(decisions["torch"], decisions["onnx"]):
        assert (a.closest_node, a.subgoal, a.window) == (b.closest_node, b.subgoal, b.window)
        np.testing.assert_allclose(a.distances, b.distances, atol=1e-4)
        assert b.trajectories.shape == (8, 8, 2) and np.isfinite(b.trajectories).all()
    assert [d.window for d in decisions["onnx"]] == [(0, 4), (1, 4), (2, 4)]


@pytest.mark.slow  # the module's export fixture took 131 s in the fast selection (2 workers, load ~3)
def test_graphs_carry_preprocessing_and_axis_names(exported):
    """A caller without strnet's Python finds the preprocessing and a named batch axis in every graph."""
    import json

    import onnx

    from strnet.deploy.onnx_export import DYNAMIC_AXES

    _, backend = exported
    meta = backend.metadata["preprocessing"]
    assert meta["mean"] == [0.485, 0.456, 0.406] and meta["std"] == [0.229, 0.224, 0.225] and meta["image_size"] == [32, 32]
    assert "1 = goal masked" in meta["goal_mask"] and "R, G, B" in meta["image_layout"] and "4:3" in meta["crop"]
    assert "max_v / frame_rate" in meta["metres"]
    for name, session in backend.sessions.items():
        axis = DYNAMIC_AXES[name]
        assert backend.metadata["dynamic_axes"][name] == axis
        for value in (*session.get_inputs(), *session.get_outputs()):
            if name == "noise_predictor_biased" and value.name.startswith("bias_"):
                continue  # the FiLM biases are (1, C_i): no dynamic axis
            assert value.shape[0] == axis, (name, value.name, value.shape)
        graph_meta = session.get_modelmeta().custom_metadata_map
        assert json.loads(graph_meta["strnet.preprocessing"]) == meta and graph_meta["strnet.dynamic_axis"] == axis
    model = onnx.load(str(backend.folder / "fusion.onnx"))
    assert [d.dim_param for d in model.graph.input[0].type.tensor_type.shape.dim][0] == "batch"
