"""Topological-map localisation: how well a policy's distance head finds its place on a map.

Deployment (`strnet.deploy.navigator`) localises by predicting the temporal distance from the
current context to each node of a window of the map and taking the arg-min as the closest node. A policy whose distance head cannot rank nodes cannot navigate, whatever its actions;
these measures say whether that is why it fails.

Offline (`strnet eval`): every test trajectory becomes a topological map whose nodes are its frames
0, k, 2k, ... (k = `every`; by default the benchmark's 0.4 m node spacing divided by the dataset's
`metric_waypoint_spacing`, `default_every`). Every frame t with a full context (t >= c * ws, as the
training samples) is localised against the nodes `closest - radius .. closest + radius` around its
true closest node (the window the Navigator searches when its previous estimate was right; radius
None: every node). Each frame is encoded once by the observation trunk; the goal trunk runs once
per (frame, node) pair, since it sees both images. Measures (`localisation_metrics`):

* `loc_top1`: fraction of frames whose arg-min predicted distance is a true closest node, i.e. a node
  whose frame is nearest to t (two nodes when t lies half-way; either counts);
* `loc_within1`: fraction whose arg-min is at most one node from a true closest node;
* `loc_top1_chance`: what a distance head that ranks at random scores on `loc_top1` (mean over
  frames of true closest candidates / candidates), to read `loc_top1` against;
* `loc_spearman`: Spearman rank correlation, pooled over all (frame, node) pairs, between the
  predicted distance and the true temporal distance (node frame - t) / ws in distance categories.
  Only nodes ahead within the trained range count, 0 <= true distance <= max_dist_cat: training
  labels goals ahead only (and other trajectories' frames as max_dist_cat), so a node behind or
  beyond the range has no label the head could have learned to rank. NaN when either side is
  constant over the pairs (a collapsed head predicting one exact value);
* `loc_distance_spread`: mean over frames of the standard deviation of the predicted distances
  across the candidate nodes (near zero: the head predicts a constant whatever the images);
* `loc_frames`, `loc_pairs`: the counts behind the fractions and the correlation.

Closed loop (`strnet bench --localisation oracle`): `nearest_node` gives the simulator's true closest
node, the privileged information the expert localises with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from strnet.evaluation.tasks import NODE_SPACING_M
from strnet.geometry import wrap_angle

# The Navigator's default search radius (`strnet.deploy.navigator.NavigatorConfig`).
NAVIGATOR_RADIUS = 4
# Beyond this heading offset from a node (degrees), the node's view centre lies outside the simulated
# camera's 75-degree field of view: the robot "faces away" from its map (`closed_loop_trace`).
FACING_AWAY_DEG = 45.0
METRICS = ("loc_top1", "loc_within1", "loc_top1_chance", "loc_spearman", "loc_distance_spread", "loc_frames", "loc_pairs")


def default_every(metric_waypoint_spacing: float, node_spacing: float = NODE_SPACING_M) -> int:
    """Frames between map nodes that give the benchmark's node spacing (metres), at least 1."""
    if not metric_waypoint_spacing > 0 or not node_spacing > 0:
        raise ValueError(f"node spacing {node_spacing} m and frame spacing {metric_waypoint_spacing} m must be positive")
    return max(1, int(round(node_spacing / metric_waypoint_spacing)))


def node_frames(num_frames: int, every: int) -> np.ndarray:
    """Frames of a trajectory's topological-map nodes: 0, every, 2 * every, ... (< num_frames)."""
    if every < 1 or num_frames < 1:
        raise ValueError(f"node_frames needs every >= 1 and num_frames >= 1, got {every}, {num_frames}")
    return np.arange(0, num_frames, every, dtype=np.int64)


def true_closest(frame: int, nodes: np.ndarray) -> np.ndarray:
    """Indices of the nodes whose frame is nearest to `frame` (one, or two when it lies half-way)."""
    gaps = np.abs(np.asarray(nodes) - frame)
    return np.flatnonzero(gaps == gaps.min())


def window(centre: int, num_nodes: int, radius: int | None) -> tuple[int, int]:
    """First and last node (inclusive) of the window `centre - radius .. centre + radius`, clipped."""
    if radius is None:
        return 0, num_nodes - 1
    return max(centre - radius, 0), min(centre + radius, num_nodes - 1)


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman rank correlation (ties take their average rank); NaN for < 2 pairs or a constant side."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"spearman needs two 1-D arrays of one length, got {x.shape} and {y.shape}")
    if len(x) < 2:
        return math.nan
    rx, ry = _average_ranks(x), _average_ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    norm = math.sqrt(float((rx**2).sum() * (ry**2).sum()))
    return float((rx * ry).sum() / norm) if norm > 0 else math.nan


def _average_ranks(values: np.ndarray) -> np.ndarray:
    order = np.argsort(values, kind="stable")
    ranks = np.empty(len(values))
    ranks[order] = np.arange(len(values), dtype=np.float64)
    _, inverse, counts = np.unique(values, return_inverse=True, return_counts=True)
    sums = np.bincount(inverse, weights=ranks)
    return sums[inverse] / counts[inverse]


def _no_grad(function):
    """torch.no_grad() as a decorator, without importing torch with this module."""
    import functools

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        import torch

        with torch.no_grad():
            return function(*args, **kwargs)

    return wrapper


@dataclass
class MapLocalisation:
    """One trajectory's map and predictions.

    predicted (T, K): the predicted distance from frame `frames[i]` (with its context) to node k; NaN
    where the node was not a candidate (outside the window). frames (T,) and nodes (K,) are frame
    indices of the trajectory.
    """

    predicted: np.ndarray
    frames: np.ndarray
    nodes: np.ndarray

    def __post_init__(self) -> None:
        self.predicted = np.asarray(self.predicted, dtype=np.float64)
        self.frames, self.nodes = np.asarray(self.frames), np.asarray(self.nodes)
        if self.predicted.shape != (len(self.frames), len(self.nodes)):
            raise ValueError(f"predicted distances have shape {self.predicted.shape}, expected (frames, nodes) = "
                             f"({len(self.frames)}, {len(self.nodes)})")


def localisation_metrics(maps: Sequence[MapLocalisation], waypoint_spacing: int = 1, max_distance: float = 20.0) -> dict[str, float]:
    """The measures of the module docstring over all frames of all maps (`loc_*` keys)."""
    correct, within, chance, spread = [], [], [], []
    true_pairs, predicted_pairs = [], []
    for m in maps:
        for row, frame in zip(m.predicted, m.frames):
            candidates = np.flatnonzero(~np.isnan(row))
            if len(candidates) == 0:
                raise ValueError(f"frame {int(frame)}: no candidate node has a predicted distance")
            truth = true_closest(int(frame), m.nodes)
            if not np.isin(truth, candidates).any():
                raise ValueError(f"frame {int(frame)}: its true closest node {truth.tolist()} is not among the candidates")
            pick = int(candidates[np.argmin(row[candidates])])  # first of equal minima, as np.argmin in the Navigator
            correct.append(pick in truth)
            within.append(int(np.abs(truth - pick).min()) <= 1)
            chance.append(np.isin(truth, candidates).sum() / len(candidates))
            spread.append(float(row[candidates].std()))
            ahead = (m.nodes[candidates] - frame) / waypoint_spacing
            keep = (ahead >= 0) & (ahead <= max_distance)
            true_pairs.append(ahead[keep])
            predicted_pairs.append(row[candidates][keep])
    if not correct:
        raise ValueError("localisation_metrics: no frames to localise")
    true_all = np.concatenate(true_pairs)
    return {
        "loc_top1": float(np.mean(correct)),
        "loc_within1": float(np.mean(within)),
        "loc_top1_chance": float(np.mean(chance)),
        "loc_spearman": spearman(np.concatenate(predicted_pairs), true_all),
        "loc_distance_spread": float(np.mean(spread)),
        "loc_frames": float(len(correct)),
        "loc_pairs": float(len(true_all)),
    }


@_no_grad
def predict_map_distances(policy, frames: Any, num_frames: int, every: int, radius: int | None,
                          waypoint_spacing: int = 1, batch_size: int = 64) -> MapLocalisation:
    """Predicted distances of every full-context frame of one trajectory to the nodes of its map.

    `policy` is a strnet policy in eval mode (STRNet, NoMaD or ViNT: `encode_observations`,
    `encode_goals`, `fuse`, `predict_distance`); `frames(indices) -> (len, 3, H, W)` float tensor of
    model-ready images of this trajectory. Each frame goes through the observation trunk once; the
    (frame, node) pairs go through the goal trunk and the fusion in batches of `batch_size`.
    """
    import torch

    context, goal_frames = policy.config.context_size, policy.config.goal_frames
    first = context * waypoint_spacing
    if num_frames <= first:
        raise ValueError(f"a trajectory of {num_frames} frames has no frame with a full context of {context} x {waypoint_spacing}")
    nodes = node_frames(num_frames, every)
    current = np.arange(first, num_frames)
    device = next(policy.parameters()).device
    images = frames(np.arange(num_frames)).to(device)  # (N, 3, H, W)
    tokens = torch.cat([policy.encode_observations(images[i : i + batch_size]) for i in range(0, num_frames, batch_size)])
    pairs = []
    for i, t in enumerate(current):
        start, end = window(int(true_closest(int(t), nodes)[0]), len(nodes), radius)
        pairs += [(i, k) for k in range(start, end + 1)]
    predicted = np.full((len(current), len(nodes)), np.nan)
    offsets = torch.arange(-context, 1, device=device) * waypoint_spacing  # context frames, oldest first
    for b in range(0, len(pairs), batch_size):
        rows, cols = (torch.as_tensor(v, device=device) for v in zip(*pairs[b : b + batch_size]))
        t = torch.as_tensor(current, device=device)[rows]
        goal = torch.as_tensor(nodes, device=device)[cols]
        recent = images[t[:, None] + offsets[-goal_frames:]].flatten(1, 2)  # the goal trunk's newest frames
        cond = policy.fuse(tokens[t[:, None] + offsets], policy.encode_goals(recent, images[goal]), torch.zeros(len(t), device=device))
        predicted[rows.cpu().numpy(), cols.cpu().numpy()] = policy.predict_distance(cond).float().squeeze(-1).cpu().numpy()
    return MapLocalisation(predicted=predicted, frames=current, nodes=nodes)


def evaluate_localisation(policy, split, every: int | None = None, radius: int | None = NAVIGATOR_RADIUS,
                          batch_size: int = 64, max_trajectories: int | None = None) -> dict[str, float]:
    """Localisation measures of `policy` on the trajectories of a `strnet.data.GNMDataset` split.

    Frames come from the split's frame store (the same preprocessing and cache as its samples);
    `every` defaults to `default_every` of the dataset's metric_waypoint_spacing. Returns the
    `localisation_metrics` keys plus `loc_every` and `loc_radius` (-1: every node).
    """
    from strnet.data.image import frames_to_tensor

    dataset, sampling = split.dataset, split.sampling
    every = every if every is not None else default_every(dataset.metric_waypoint_spacing)
    ws = dataset.waypoint_spacing
    table = split.index.table
    was_training = policy.training
    policy.eval()
    maps = []
    try:
        for traj in range(len(table) if max_trajectories is None else min(max_trajectories, len(table))):
            length = table.length(traj)
            if length <= policy.config.context_size * ws:
                continue

            def load(indices, traj=traj):
                stacked = frames_to_tensor(split.frames.get(traj, list(indices)), sampling.normalize_images)
                return stacked.reshape(len(indices), 3, *stacked.shape[-2:])

            maps.append(predict_map_distances(policy, load, length, every, radius, ws, batch_size))
    finally:
        policy.train(was_training)
    if not maps:
        raise ValueError(f"dataset {dataset.name!r}: no trajectory is long enough to localise in")
    metrics = localisation_metrics(maps, ws, sampling.max_dist_cat)
    return {**metrics, "loc_every": float(every), "loc_radius": float(-1 if radius is None else radius)}


def nearest_node(position: np.ndarray, node_positions: np.ndarray, previous: int, radius: int) -> int:
    """The node nearest (Euclidean) to `position` among `previous - radius .. previous + radius`.

    The benchmark's oracle localisation: the simulator's true pose against the node poses, searched in
    the same window as the Navigator (and as the expert), so a route that passes near itself does not
    make the closest node jump ahead or back along the map.
    """
    node_positions = np.asarray(node_positions, dtype=np.float64)[:, :2]
    start, end = window(int(previous), len(node_positions), radius)
    gaps = np.linalg.norm(node_positions[start : end + 1] - np.asarray(position, dtype=np.float64)[:2], axis=1)
    return start + int(np.argmin(gaps))


def heading_offsets(poses: np.ndarray, node_poses: np.ndarray, nodes: Sequence[int]) -> np.ndarray:
    """Degrees in [0, 180] between each pose's heading and the heading of its node (`nodes[i]` for
    `poses[i]`); a map node faces along the route, so this is how far the robot looks away from it."""
    poses, node_poses = np.asarray(poses, dtype=np.float64), np.asarray(node_poses, dtype=np.float64)
    offsets = poses[: len(nodes), 2] - node_poses[np.asarray(nodes, dtype=np.int64), 2]
    return np.degrees(np.abs(wrap_angle(offsets)))


def closed_loop_trace(poses: np.ndarray, node_poses: np.ndarray, closest_nodes: list[int], radius: int) -> dict:
    """Where a learned closest node stood against the true one during a closed-loop episode.

    `closest_nodes[i]` is the Navigator's closest node at decision i, taken at `poses[i]` (the episode's
    driven poses, one per decision and then the final one; -1 where the Navigator was not ready yet).
    The true node follows the robot's pose as the oracle's does (`nearest_node`, from node 0, in the
    same window). -> the per-step true nodes, `closest_at_true` (fraction of the localised decisions
    whose closest node is the true one), `closest_ahead` (fraction whose closest node lies ahead of
    it along the map), `facing_away` (fraction taken facing more than FACING_AWAY_DEG from the true
    node's heading, `heading_offsets`), `closest_at_true_facing` (`closest_at_true` over the others)
    and `true_nodes_short` (how many nodes the true node of the last decision lies before the map's
    last node: where a declared arrival really was; -1 without decisions)."""
    true, previous = [], 0
    for pose in np.asarray(poses, dtype=np.float64)[: len(closest_nodes)]:
        previous = nearest_node(pose, node_poses, previous, radius)
        true.append(previous)
    learned = np.asarray(closest_nodes, dtype=np.int64)
    localised = learned >= 0
    learned, truth = learned[localised], np.asarray(true, dtype=np.int64)[localised]
    away = heading_offsets(poses, node_poses, true)[localised] > FACING_AWAY_DEG
    hits = learned == truth
    nan = float("nan")
    return {"true_nodes": true,
            "true_nodes_short": len(node_poses) - 1 - true[-1] if true else -1,
            "closest_at_true": float(np.mean(hits)) if len(truth) else nan,
            "closest_ahead": float(np.mean(learned > truth)) if len(truth) else nan,
            "facing_away": float(np.mean(away)) if len(truth) else nan,
            "closest_at_true_facing": float(np.mean(hits[~away])) if (~away).any() else nan}
