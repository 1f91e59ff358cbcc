"""Localisation pairs: a policy's own frames against the nodes of the map it was driving.

The distance head localises the robot on a topological map by the arg-min of its predicted distances to
the nodes of a window (`strnet.deploy.navigator`). Its labels come from trajectories: a goal is a later
frame of the same drive, so the current frame and the goal are frames of one drive, and the frames are
the expert's. Closed loop, the robot stands between and beside the nodes, facing where its policy
turned it, and the head ranks the window far worse there (docs/design.md, "Localisation on the
policy's own states"). A node-pair dataset labels exactly those cases: every frame of a policy's drive
against every node of the window around the node nearest to it, with the straight-line distance from
the frame's pose to the node's pose in distance categories. The nearest node has the smallest label, so
a head that fits the labels picks the oracle's node (`strnet.evaluation.localisation.nearest_node`).

Layout (GNM trajectories, written by `strnet sim dagger --node-pairs`): a drive trajectory holds the
policy's frames and poses, a map trajectory the node images and poses, and the drive's folder a file
`node_pairs.pkl`:

    {"map": map trajectory name, "frame": (P,) int, "node": (P,) int, "metres": (P,) float}

A dataset entry with `node_pairs: true` draws these pairs instead of the GNM goal rule: the context is
the drive's frames up to `frame` (spaced as any dataset's), the goal the map's frame `node`, the
distance label round(metres / (metric_waypoint_spacing * waypoint_spacing)) capped at the largest
category; such a sample has no action label (action mask 0) and is never a negative.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np

from strnet.data.dataset import GNMDataset
from strnet.outputs import atomic_file

NODE_PAIRS_FILE = "node_pairs.pkl"
PAIR_KEYS = ("map", "frame", "node", "metres")


def write_node_pairs(folder: Path, map_trajectory: str, frames: np.ndarray, nodes: np.ndarray, metres: np.ndarray) -> None:
    """Write a drive's pairs into its (already written) trajectory folder."""
    frames, nodes, metres = np.asarray(frames, np.int64), np.asarray(nodes, np.int64), np.asarray(metres, np.float64)
    if not len(frames) == len(nodes) == len(metres):
        raise ValueError(f"node pairs need equally many frames, nodes and distances, got {len(frames)}, {len(nodes)}, {len(metres)}")
    with atomic_file(Path(folder) / NODE_PAIRS_FILE) as temp, open(temp, "wb") as f:
        pickle.dump({"map": str(map_trajectory), "frame": frames, "node": nodes, "metres": metres}, f)


def read_node_pairs(path: Path) -> dict[str, Any]:
    """The pairs of one drive; a clear error names the file and what is wrong with it."""
    try:
        with open(path, "rb") as f:
            pairs = pickle.load(f)
    except (OSError, pickle.UnpicklingError, EOFError) as error:
        raise ValueError(f"{path}: cannot read node pairs ({error})") from error
    if not isinstance(pairs, dict) or any(key not in pairs for key in PAIR_KEYS):
        raise ValueError(f"{path}: node pairs must be a dict with keys {PAIR_KEYS}")
    lengths = {key: len(pairs[key]) for key in PAIR_KEYS[1:]}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"{path}: node pair arrays differ in length {lengths}")
    if len(pairs["metres"]) and (not np.all(np.isfinite(pairs["metres"])) or np.min(pairs["metres"]) < 0):
        raise ValueError(f"{path}: node pair distances must be finite metres >= 0")
    return pairs


class NodePairDataset(GNMDataset):
    """One split of a node-pair dataset (module docstring); the trajectories load as any GNM dataset's."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        table, ws = self.index.table, self.dataset.waypoint_spacing
        ids = {name: i for i, name in enumerate(table.names)}
        first = self.sampling.context_size * ws  # a full context, as the GNM rows
        spacing = self.dataset.metric_waypoint_spacing * ws
        rows = []
        for traj, name in enumerate(table.names):
            path = self.data_folder / name / NODE_PAIRS_FILE
            if not path.exists():
                continue
            pairs = read_node_pairs(path)
            if pairs["map"] not in ids:
                raise ValueError(f"{path}: map trajectory {pairs['map']!r} is not in split {self.split!r} of dataset {self.dataset.name!r}")
            map_id = ids[pairs["map"]]
            frame, node = np.asarray(pairs["frame"], np.int64), np.asarray(pairs["node"], np.int64)
            bad = (frame >= table.length(traj)) | (frame < 0) | (node < 0) | (node >= table.length(map_id))
            if bad.any():
                raise ValueError(f"{path}: pair {int(np.argmax(bad))} names a frame or node outside its trajectory")
            keep = frame >= first
            category = np.minimum(np.rint(np.asarray(pairs["metres"])[keep] / spacing), self.max_dist_cat).astype(np.int64)
            rows.append(np.stack([np.full(keep.sum(), traj), frame[keep], np.full(keep.sum(), map_id), node[keep], category], axis=1))
        if not rows or sum(len(r) for r in rows) == 0:
            raise ValueError(f"dataset {self.dataset.name!r} split {self.split!r}: node_pairs is set but no trajectory has "
                             f"a {NODE_PAIRS_FILE} with a frame of full context (>= {first})")
        self.pairs = np.concatenate(rows)

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not 0 <= i < len(self):
            raise IndexError(f"sample {i} out of range for a dataset of {len(self)} samples")
        sampling, ws = self.sampling, self.dataset.waypoint_spacing
        traj, t, map_id, node, distance = (int(v) for v in self.pairs[i])
        obs = self.frames.get(traj, [t - k * ws for k in range(sampling.context_size, -1, -1)])
        goal = self.frames.get(map_id, [node])
        if self.split == "train" and sampling.flip_prob > 0:
            if np.random.default_rng((sampling.seed, self.epoch, i, 1)).uniform() < sampling.flip_prob:
                obs, goal = obs[:, :, ::-1], goal[:, :, ::-1]  # a mirrored scene: the same distance
        actions = np.zeros((sampling.len_traj_pred, 4 if sampling.learn_angle else 2))
        return self.sample_dict(i, traj, t, map_id, node, obs, goal, actions, distance, False, np.zeros(2), False)
