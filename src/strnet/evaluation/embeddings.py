"""The paper's embedding figure: goal-conditioned embeddings of test samples, coloured by temporal distance.

The paper shows t-SNE maps of the condition vectors `encode(context, goal)` of test samples, coloured by
the true temporal distance between the context's current frame and the goal: NoMaD's entangled,
STRNet's separated by distance. Here, for any set of policies on the same samples:

- `collect_embeddings(policy, dataset)`: (N, D) condition vectors and (N,) distance labels of the
  positive (same-trajectory) goals of a GNM split, the goal unmasked;
- `embedding_scores(embeddings, distances)`: numbers that do not depend on the picture:
  `knn_r2`, the cross-validated R^2 of a k-nearest-neighbour regression of the distance from the
  (standardised) embedding, leave-one-out (1: the neighbourhood fixes the distance; 0: no better than the
  mean), and
  `pair_spearman`, the Spearman correlation between the Euclidean distance of two embeddings and the
  difference of their temporal distances, over sampled pairs;
- `plot_tsne(...)`: the t-SNE maps side by side (scikit-learn: `pip install 'strnet[analysis]'`);
- `strnet embeddings RUN [RUN ...] --out DIR`: all of it for trained runs, each on the test split of the
  data it was trained on (the first run's data unless `--data-from` names another run).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Sequence

import numpy as np


def collect_embeddings(policy, dataset, max_samples: int = 500, batch_size: int = 64, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """-> (embeddings (N, D), distances (N,)) of up to `max_samples` positive samples of `dataset`.

    Samples are drawn without replacement with a seeded generator; negatives (goals from other
    trajectories, no temporal distance) are left out.
    """
    import torch

    order = np.random.default_rng(seed).permutation(len(dataset))
    embeddings, distances = [], []
    batch: list[dict[str, Any]] = []
    policy = policy.eval()

    def flush() -> None:
        obs = torch.stack([b["obs_image"] for b in batch])
        goal = torch.stack([b["goal_image"] for b in batch])
        with torch.no_grad():
            embeddings.append(policy.encode(obs, goal).float().cpu().numpy())
        distances.append(np.array([int(b["distance"]) for b in batch]))
        batch.clear()

    count = 0
    for i in order:
        sample = dataset[int(i)]
        if bool(sample.get("goal_is_negative", False)):
            continue
        batch.append(sample)
        count += 1
        if len(batch) == batch_size:
            flush()
        if count >= max_samples:
            break
    if batch:
        flush()
    if not embeddings:
        raise ValueError(f"{dataset!r}: no positive samples to embed")
    return np.concatenate(embeddings), np.concatenate(distances)


def knn_r2(embeddings: np.ndarray, distances: np.ndarray, k: int = 10) -> float:
    """Leave-one-out R^2 of predicting each sample's distance as the mean of its k nearest neighbours'
    (Euclidean, standardised embedding dimensions)."""
    x = np.asarray(embeddings, dtype=np.float64)
    y = np.asarray(distances, dtype=np.float64)
    x = (x - x.mean(0)) / (x.std(0) + 1e-12)
    squared = np.sum(x * x, axis=1)
    gaps = squared[:, None] + squared[None, :] - 2.0 * x @ x.T
    np.fill_diagonal(gaps, np.inf)
    k = min(k, len(y) - 1)
    neighbours = np.argpartition(gaps, k - 1, axis=1)[:, :k]
    predicted = y[neighbours].mean(axis=1)
    variance = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - float(np.sum((y - predicted) ** 2)) / variance if variance > 0 else float("nan")


def embedding_scores(embeddings: np.ndarray, distances: np.ndarray, k: int = 10, pairs: int = 20000, seed: int = 0) -> dict[str, float]:
    """k-NN R^2 (leave-one-out) and the pairwise Spearman correlation; see the module docstring."""
    from scipy.stats import spearmanr

    x = np.asarray(embeddings, dtype=np.float64)
    y = np.asarray(distances, dtype=np.float64)
    n = len(y)
    if n < 3:
        raise ValueError(f"embedding_scores needs at least 3 samples, got {n}")
    rng = np.random.default_rng(seed)
    i, j = rng.integers(0, n, size=(2, pairs))
    keep = i != j
    gap = np.linalg.norm(x[i[keep]] - x[j[keep]], axis=1)
    rho = spearmanr(gap, np.abs(y[i[keep]] - y[j[keep]])).statistic
    return {"knn_r2": knn_r2(x, y, k), "pair_spearman": float(rho), "samples": int(n)}


def tsne_2d(embeddings: np.ndarray, seed: int = 0) -> np.ndarray:
    """(N, D) -> (N, 2) t-SNE coordinates (scikit-learn, perplexity min(30, (N - 1) / 3))."""
    from sklearn.manifold import TSNE

    x = np.asarray(embeddings, dtype=np.float64)
    x = (x - x.mean(0)) / (x.std(0) + 1e-8)
    perplexity = float(min(30.0, max((len(x) - 1) / 3.0, 2.0)))
    return TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(x)


def plot_tsne(path: str | Path, panels: Sequence[tuple[str, np.ndarray, np.ndarray, dict[str, float]]], seed: int = 0) -> Path:
    """panels: (title, embeddings, distances, scores) -> one PNG with the t-SNE maps side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from strnet.outputs import atomic_file

    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.0), squeeze=False)
    vmax = max(float(np.max(d)) for _, _, d, _ in panels)
    for ax, (title, embeddings, distances, scores) in zip(axes[0], panels):
        points = tsne_2d(embeddings, seed)
        sc = ax.scatter(points[:, 0], points[:, 1], c=distances, cmap="viridis", s=6, vmin=0, vmax=vmax)
        ax.set_title(f"{title}\nk-NN R2 {scores['knn_r2']:.2f}, pair Spearman {scores['pair_spearman']:.2f}", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(sc, ax=axes[0].tolist(), label="temporal distance (frames / waypoint spacing)")
    path = Path(path)
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def run_test_split(run: str | Path, cache_dir: str | Path | None = None):
    """The test split of the first dataset a run folder was trained on, sampled as in training (its config.yaml)."""
    from strnet.config import read_yaml
    from strnet.data.config import SamplingConfig, datasets_from_training_config
    from strnet.data.dataset import GNMDataset

    config_file = Path(run) / "config.yaml"
    if not config_file.is_file():
        raise FileNotFoundError(f"{run}: no config.yaml (expected a run folder written by strnet train)")
    config = read_yaml(config_file)
    overrides = {} if cache_dir is None else {"cache_dir": str(cache_dir)}
    sampling = SamplingConfig.from_training_config(config, **overrides)
    dataset = datasets_from_training_config(config)[0]
    if dataset.test is None:
        raise ValueError(f"{config_file}: dataset {dataset.name!r} has no test split")
    return GNMDataset(dataset, sampling, "test", dataset_index=0)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "embeddings", help="t-SNE of trained policies' goal-conditioned embeddings, coloured by temporal distance",
        description="Condition vectors encode(context, goal) of positive test samples for each run, scored by "
                    "k-NN R^2 and pair Spearman against the temporal distance, and drawn as t-SNE maps side by side.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("runs", nargs="+", help="run folders of strnet train (each with its config.yaml)")
    p.add_argument("--out", required=True, help="folder for tsne.png and scores.json")
    p.add_argument("--data-from", default=None, help="the run whose test split every run is scored on (default: the first)")
    p.add_argument("--samples", type=int, default=500, help="positive test samples per run")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_embeddings_command)


def _embeddings_command(args) -> int:
    import json

    from strnet.loading import load_policy
    from strnet.outputs import atomic_write_text

    dataset = run_test_split(args.data_from or args.runs[0])
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    panels, scores = [], {}
    for run in args.runs:
        policy = load_policy(run)
        embeddings, distances = collect_embeddings(policy, dataset, max_samples=args.samples, seed=args.seed)
        scores[str(run)] = embedding_scores(embeddings, distances, seed=args.seed)
        panels.append((Path(run).name, embeddings, distances, scores[str(run)]))
        print(f"{run}: {len(distances)} samples, k-NN R^2 {scores[str(run)]['knn_r2']:.3f}, "
              f"pair Spearman {scores[str(run)]['pair_spearman']:.3f}")
    atomic_write_text(out / "scores.json", json.dumps(scores, indent=2) + "\n")
    figure = plot_tsne(out / "tsne.png", panels, seed=args.seed)
    print(f"wrote {figure} and {out / 'scores.json'}")
    return 0
