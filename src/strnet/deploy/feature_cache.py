"""The frame-feature cache of the control loop (docs/design.md, "Public API" and "Deployment").

The reference re-encodes all c+1 context frames for every candidate node at every step, although a
frame's observation feature depends on nothing but the frame. The cache keeps the last c+1 frames
together with their features: each camera frame goes through the observation trunk exactly once,
when it arrives, and the (c+1, D) token block is shared by every candidate node of every later step.
"""

from __future__ import annotations

from collections import deque
from typing import Callable

import numpy as np

Encoder = Callable[[np.ndarray], np.ndarray]


class FrameFeatureCache:
    """A ring of the newest `capacity` frames (3, H, W) and their observation features (D,)."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"FrameFeatureCache: capacity={capacity} must be >= 1 (context_size + 1)")
        self.capacity = capacity
        self._frames: deque[np.ndarray] = deque(maxlen=capacity)
        self._features: deque[np.ndarray] = deque(maxlen=capacity)
        self.frames_encoded = 0  # how many times the observation trunk ran (one per pushed frame)

    def __len__(self) -> int:
        return len(self._frames)

    @property
    def full(self) -> bool:
        return len(self._frames) == self.capacity

    def clear(self) -> None:
        self._frames.clear()
        self._features.clear()

    def push(self, frame: np.ndarray, encode: Encoder) -> None:
        """Add the newest frame (3, H, W); `encode` maps (1, 3, H, W) -> (1, D) and runs once here."""
        feature = encode(frame[None])[0]
        self.frames_encoded += 1
        self._frames.append(frame)
        self._features.append(feature)

    def pad_to_capacity(self) -> None:
        """Repeat the oldest frame (and its feature) until the context is full, without encoding."""
        while 0 < len(self._frames) < self.capacity:
            self._frames.appendleft(self._frames[0])
            self._features.appendleft(self._features[0])

    def frames(self) -> np.ndarray:
        """(c+1, 3, H, W), oldest first."""
        return np.stack(list(self._frames))

    def tokens(self) -> np.ndarray:
        """(c+1, D), oldest first."""
        return np.stack(list(self._features))

    def newest(self) -> np.ndarray:
        """(3, H, W): the current frame."""
        return self._frames[-1]
