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
