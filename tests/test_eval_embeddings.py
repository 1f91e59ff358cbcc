"""Embedding scores (k-NN R^2, pairwise Spearman) on hand-made cases, and the embeddings of a real split."""

import numpy as np
import pytest
import torch

from strnet.evaluation.embeddings import embedding_scores, knn_r2


def test_scores_separate_ordered_from_random_embeddings():
    rng = np.random.default_rng(0)
    distances = rng.integers(1, 21, size=200)
    ordered = np.stack([distances, np.zeros(200)], axis=1) + 0.01 * rng.standard_normal((200, 2))
    random = rng.standard_normal((200, 8))
    good, bad = embedding_scores(ordered, distances), embedding_scores(random, distances)
    assert good["knn_r2"] > 0.95 and good["pair_spearman"] > 0.95
    assert bad["knn_r2"] < 0.1 and abs(bad["pair_spearman"]) < 0.1


def test_knn_r2_hand_worked():
    # Two clusters; each point's single nearest neighbour is its cluster mate with the same label.
    x = np.array([[0.0], [0.1], [10.0], [10.1]])
    y = np.array([1.0, 1.0, 5.0, 5.0])
    assert knn_r2(x, y, k=1) == pytest.approx(1.0)


def test_tsne_plot(tmp_path):
    pytest.importorskip("sklearn")
    from strnet.evaluation.embeddings import plot_tsne

    rng = np.random.default_rng(0)
    d = rng.integers(1, 21, size=40)
    e = rng.standard_normal((40, 4))
    path = plot_tsne(tmp_path / "tsne.png", [("a", e, d, embedding_scores(e, d)), ("b", e, d, embedding_scores(e, d))])
    assert path.stat().st_size > 1000


def test_embeddings_cli_scores_and_draws_trained_runs(tmp_path, capsys):
    pytest.importorskip("sklearn")
    import json

    from helpers.training import tiny_config, write_tiny_dataset

    from strnet.cli import main
    from strnet.training.config import RunConfig
    from strnet.training.trainer import train

    data = write_tiny_dataset(tmp_path)
    runs = []
    for arch in ("nomad", "strnet"):
        config = tiny_config(arch, data, max_steps=2, obs_encoder="convnet-small", trunk_norm="batch")
        runs.append(str(train(RunConfig.from_mapping(config), run_dir=tmp_path / arch)))
    out = tmp_path / "emb"
    assert main(["embeddings", *runs, "--out", str(out), "--samples", "24"]) == 0
    scores = json.loads((out / "scores.json").read_text())
    assert sorted(scores) == sorted(runs)
    for run in runs:
        assert set(scores[run]) >= {"knn_r2", "pair_spearman"} and all(np.isfinite(v) for v in scores[run].values())
    assert (out / "tsne.png").stat().st_size > 1000
    assert "k-NN R^2" in capsys.readouterr().out

    assert main(["embeddings", str(tmp_path / "emb"), "--out", str(tmp_path / "x")]) != 0  # no config.yaml
    assert "no config.yaml" in capsys.readouterr().err
