"""Collision model: the robot is a disc; walls are segments; obstacles keep their true footprints.

MiniWorld itself treats every entity as a circle, which makes boxes and cars far too fat or too thin
depending on their aspect ratio; here a box blocks exactly its oriented rectangle. Contact is a state
(touching or not); a collision *event* is counted once at the onset of contact (`ContactCounter`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from strnet.sim.geometry import point_box_distance, point_circle_distance, point_segment_distance
from strnet.sim.layout import SceneLayout


@dataclass
class CollisionWorld:
    """Walls (M, 2, 2), boxes (centres, half sizes, yaws) and discs (centres, radii) of one scene."""

    walls: np.ndarray
    box_centers: np.ndarray
    box_half_sizes: np.ndarray
    box_yaws: np.ndarray
    circle_centers: np.ndarray
    circle_radii: np.ndarray

    @classmethod
    def from_layout(cls, layout: SceneLayout) -> "CollisionWorld":
        boxes = [o for o in layout.obstacles if o.shape == "box"]
        circles = [o for o in layout.obstacles if o.shape == "circle"]
        return cls(
            walls=layout.walls(),
            box_centers=np.array([(o.x, o.y) for o in boxes], dtype=float).reshape(-1, 2),
            box_half_sizes=np.array([o.half_size for o in boxes], dtype=float).reshape(-1, 2),
            box_yaws=np.array([o.yaw for o in boxes], dtype=float).reshape(-1),
            circle_centers=np.array([(o.x, o.y) for o in circles], dtype=float).reshape(-1, 2),
            circle_radii=np.array([o.radius for o in circles], dtype=float).reshape(-1),
        )

    def clearance(self, points: np.ndarray, chunk: int = 8192) -> np.ndarray:
        """Distance (N,) from each point to the nearest wall or obstacle footprint (0 inside one)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.full(len(points), np.inf)
        for start in range(0, len(points), chunk):
            p = points[start : start + chunk]
            d = np.full(len(p), np.inf)
            if len(self.walls):
                d = np.minimum(d, point_segment_distance(p, self.walls).min(axis=1))
            if len(self.box_centers):
                d = np.minimum(d, point_box_distance(p, self.box_centers, self.box_half_sizes, self.box_yaws).min(axis=1))
            if len(self.circle_centers):
                d = np.minimum(d, point_circle_distance(p, self.circle_centers, self.circle_radii).min(axis=1))
            out[start : start + chunk] = d
        return out

    def collides(self, position: np.ndarray, radius: float) -> bool:
        """Whether a disc of `radius` at `position` (2,) overlaps a wall or an obstacle."""
        return bool(self.clearance(np.asarray(position, dtype=float)[None])[0] < radius)


class ContactCounter:
    """Counts collision events at contact onset: touching for many steps is one collision."""

    def __init__(self) -> None:
        self.count = 0
        self.in_contact = False

    def reset(self) -> None:
        self.count = 0
        self.in_contact = False

    def update(self, in_contact: bool) -> bool:
        """Feed this step's contact state; returns True when a new collision starts now."""
        onset = bool(in_contact) and not self.in_contact
        self.in_contact = bool(in_contact)
        self.count += int(onset)
        return onset


def count_contact_onsets(contacts: np.ndarray) -> int:
    """Number of False -> True transitions in a contact sequence (a contact at step 0 counts)."""
    contacts = np.asarray(contacts, dtype=bool).reshape(-1)
    if len(contacts) == 0:
        return 0
    return int(contacts[0]) + int(np.sum(contacts[1:] & ~contacts[:-1]))


class StuckDetector:
    """Flags a robot that moved less than `min_progress` metres over the last `window` steps."""

    def __init__(self, window: int, min_progress: float) -> None:
        if window < 1:
            raise ValueError(f"stuck window must be >= 1 step, got {window}")
        if min_progress < 0:
            raise ValueError(f"stuck min_progress must be >= 0, got {min_progress}")
        self.window = window
        self.min_progress = min_progress
        self.history: list[np.ndarray] = []

    def reset(self, position: np.ndarray) -> None:
        self.history = [np.asarray(position, dtype=float).copy()]

    def update(self, position: np.ndarray) -> bool:
        """Add this step's position; True when the robot has been stuck for a full window."""
        self.history.append(np.asarray(position, dtype=float).copy())
        if len(self.history) > self.window + 1:
            self.history.pop(0)
        if len(self.history) <= self.window:
            return False
        span = np.stack(self.history)
        return bool(np.max(np.linalg.norm(span - span[0], axis=1)) < self.min_progress)
