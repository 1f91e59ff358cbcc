"""NaviBridger's rule-based ("handcraft") prior as a pure function on arrays, without PyTorch (Ren et al.,
CVPR 2025; docs/design.md, "NaviBridger").

From the states head's class probabilities and end-point coordinates, each row draws a direction class,
an angle in that class's bin and a path length around the norm of the last coordinate (both spreads grow
as the class probability falls), and lays a parabola through the origin and that end point. The policy's
`HandcraftPrior` (navibridger.py, PyTorch draws for the class) and the onnxruntime backend (onnx_backend.py,
any draws) both call `HandcraftRule.sample`, so the two deployment paths share one implementation.

Kept as the reference computes it, defects included (docs/design.md lists them): the points are stacked as
(parabola value, linear coordinate), the origin is the first of the L points, a negative sampled length
flips the direction.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

DRAW_NAMES = ("category", "angle", "length", "h")


@dataclass(frozen=True)
class HandcraftRule:
    """The prior's settings (the reference YAML keys angle_ranges, min/max_std_angle, min/max_std_length,
    action_stats, len_traj_pred)."""

    angle_ranges: tuple[tuple[float, float], ...]
    angle_std: tuple[float, float]
    length_std: tuple[float, float]
    action_low: tuple[float, float]
    action_high: tuple[float, float]
    len_traj_pred: int

    @classmethod
    def from_config(cls, config: Any) -> "HandcraftRule":
        """From a NaviBridgerConfig or its `to_dict()` mapping (what an ONNX export stores)."""
        get = config.get if isinstance(config, Mapping) else lambda key: getattr(config, key)
        stats = get("action_stats")
        return cls(
            angle_ranges=tuple((float(a), float(b)) for a, b in get("angle_ranges")),
            angle_std=(float(get("min_std_angle")), float(get("max_std_angle"))),
            length_std=(float(get("min_std_length")), float(get("max_std_length"))),
            action_low=tuple(float(v) for v in stats["min"]),
            action_high=tuple(float(v) for v in stats["max"]),
            len_traj_pred=int(get("len_traj_pred")),
        )

    def sample(self, probs: np.ndarray, coords: np.ndarray, category: Callable[[np.ndarray], int],
               rng: np.random.RandomState, record: dict[str, Any] | None = None) -> np.ndarray:
        """probs (N, class_num) float32, coords (N, L, 2) float32 -> x_T (N, L, 2) float32, normalised deltas.

        Per row, in the reference's order: `category(probs_row)` (the class), then `rng.normal` (angle),
        `rng.normal` (length) and `rng.uniform` (parabola vertex). The spreads are computed in float32 from
        the float32 probability, as the reference computes them from its tensors. `record` receives the draws
        and the positions."""
        probs = np.asarray(probs, dtype=np.float32)
        coords = np.asarray(coords, dtype=np.float32)
        rows = []
        draws: dict[str, list] = {name: [] for name in DRAW_NAMES}
        one = np.float32(1)
        for p, c in zip(probs, coords):
            chosen = int(category(p))
            confidence = p[chosen]
            angle_std = np.float32(self.angle_std[0]) + np.float32(self.angle_std[1] - self.angle_std[0]) * (one - confidence)
            length_std = np.float32(self.length_std[0]) + np.float32(self.length_std[1] - self.length_std[0]) * (one - confidence)
            length_mean = np.sqrt(c[-1, 0] ** 2 + c[-1, 1] ** 2)
            low, high = self.angle_ranges[chosen]
            angle = rng.normal(loc=(low + high) / 2, scale=float(angle_std))
            length = rng.normal(loc=float(length_mean), scale=float(length_std))
            x_end = length * np.cos(np.radians(angle))
            y_end = length * np.sin(np.radians(angle))
            if y_end >= 0:
                h = rng.uniform(x_end, x_end * 2)
            else:
                middle, half = x_end / 2, x_end / 2
                h = rng.uniform(middle - half / 2, middle - half / 4)
            a = y_end / (x_end * (x_end - 2 * h))  # unguarded, as in the reference (x_end = 0 divides by zero)
            k = -a * h**2
            xs = np.linspace(0, x_end, self.len_traj_pred)
            rows.append(np.stack((a * (xs - h) ** 2 + k, xs), axis=1))  # (y(x), x): the reference's order
            for name, value in zip(DRAW_NAMES, (chosen, angle, length, h)):
                draws[name].append(value)
        positions = np.stack(rows)
        deltas = np.diff(positions, axis=1, prepend=np.zeros_like(positions[:, :1]))
        low, high = np.asarray(self.action_low, dtype=np.float64), np.asarray(self.action_high, dtype=np.float64)
        normalized = (deltas - low) / (high - low) * 2 - 1
        if record is not None:
            record.update({k: np.asarray(v) for k, v in draws.items()}, positions=positions)
        return normalized.astype(np.float32)
