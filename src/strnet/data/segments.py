"""Cutting a robot recording into GNM trajectories: rate sampling and backward-motion removal.

Both are pure functions, used by the bag converter and tested on hand-made sequences.

* `RateSampler` follows the reference's synchronisation: keep the latest image and the latest
  odometry message; whenever a message arrives at least 1/rate seconds after the last emitted sample
  (the first one is measured from the start of the recording) and both are known, emit the pair.
  Without odometry (`needs_odom=False`, for replaying a bag that has none) images alone are sampled.
* `forward_segments` keeps the maximal runs of frames where every step moves forward along the
  previous heading by at least `eps` metres (the reference's `is_backwards` test, so standing still
  also cuts), dropping runs shorter than `min_frames`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from strnet.geometry import forward_progress


@dataclass
class RateSampler:
    """Streaming (image, odometry) pairing at a fixed rate.

    Feed messages in time order with `image(t, payload)` / `odom(t, payload)`; each returns the pair
    `(t, image_payload, odom_payload)` when a sample is due, else None. Times are nanoseconds. With
    `needs_odom=False` a sample needs only an image; its odometry payload is the latest one or None.
    """

    rate_hz: float
    start_ns: int
    needs_odom: bool = True
    _last_ns: int = field(init=False)
    _image: Any = field(default=None, init=False)
    _odom: Any = field(default=None, init=False)

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate must be a positive number of Hz, got {self.rate_hz!r}")
        self._period_ns = 1e9 / self.rate_hz
        self._last_ns = int(self.start_ns)

    def _maybe_emit(self, t_ns: int):
        if self._image is not None and (self._odom is not None or not self.needs_odom) and t_ns - self._last_ns >= self._period_ns:
            self._last_ns = t_ns
            return t_ns, self._image, self._odom
        return None

    def image(self, t_ns: int, payload: Any):
        self._image = payload
        return self._maybe_emit(t_ns)

    def odom(self, t_ns: int, payload: Any):
        self._odom = payload
        return self._maybe_emit(t_ns)


def forward_segments(position: np.ndarray, yaw: np.ndarray, min_frames: int = 2, eps: float = 1e-5) -> list[tuple[int, int]]:
    """Frame ranges [start, stop) of forward-moving runs.

    Args:
        position: (N, 2) metres; yaw: (N,) radians.
        min_frames: shortest run kept.
        eps: least forward motion (metres per step) that counts as moving forward.

    Returns:
        Sorted, disjoint [start, stop) ranges, each of at least `min_frames` frames.
    """
    if min_frames < 1:
        raise ValueError(f"min_frames must be >= 1, got {min_frames}")
    n = len(position)
    if n == 0:
        return []
    forward = forward_progress(position, yaw) >= eps
    segments = []
    start = 0
    for step in range(n - 1):
        if not forward[step]:
            segments.append((start, step + 1))
            start = step + 1
    segments.append((start, n))
    return [(a, b) for a, b in segments if b - a >= min_frames]
