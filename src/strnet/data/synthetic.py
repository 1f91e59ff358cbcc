"""Small synthetic GNM trajectories for tests, benchmarks and demos (real files, known poses).

Frames are random-texture JPEGs seeded by (seed, trajectory name, frame index), so every frame is
distinct and a test can tell which frame was loaded. Pose generators give the hand-checkable shapes
the label tests use: a straight line and a constant-curvature turn.
"""

from __future__ import annotations

import os
import zlib
from pathlib import Path
from typing import Sequence

import numpy as np

from strnet.data.trajectory import encode_jpeg, write_trajectory


def straight_line(n: int, step: float = 0.25, yaw: float = 0.0, origin: Sequence[float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """n poses `step` metres apart along heading `yaw`: position (n, 2), yaw (n,)."""
    k = np.arange(n, dtype=np.float64)[:, None]
    position = np.asarray(origin, dtype=np.float64) + k * step * np.array([np.cos(yaw), np.sin(yaw)])
    return position, np.full(n, float(yaw))


def turn(n: int, radius: float = 2.0, step_angle: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """n poses on a left (counter-clockwise) circle from the origin, heading along +x at frame 0.

    Frame k is at angle phi_k = k * step_angle: position (R sin phi, R (1 - cos phi)), yaw phi.
    """
    phi = np.arange(n, dtype=np.float64) * step_angle
    return np.stack([radius * np.sin(phi), radius * (1.0 - np.cos(phi))], axis=1), phi


def synthetic_frame(name: str, index: int, size: Sequence[int] = (80, 60), seed: int = 0) -> bytes:
    """A random-texture JPEG of (width, height) `size`, unique to (seed, name, index)."""
    rng = np.random.default_rng((seed, zlib.crc32(name.encode()), index))
    width, height = (int(v) for v in size)
    coarse = rng.integers(0, 256, size=(max(1, height // 4), max(1, width // 4), 3), dtype=np.uint8)
    image = np.repeat(np.repeat(coarse, 4, axis=0), 4, axis=1)[:height, :width]
    image = np.pad(image, ((0, height - image.shape[0]), (0, width - image.shape[1]), (0, 0)), mode="edge")
    return encode_jpeg(image, quality=90)


def write_synthetic_trajectory(
    out_dir: str | os.PathLike,
    name: str,
    position: np.ndarray,
    yaw: np.ndarray,
    size: Sequence[int] = (80, 60),
    seed: int = 0,
) -> Path:
    """Write a GNM trajectory with the given poses and synthetic frames; returns its folder."""
    frames = (synthetic_frame(name, i, size, seed) for i in range(len(position)))
    return write_trajectory(out_dir, name, frames, position, yaw)


def write_synthetic_dataset(
    out_dir: str | os.PathLike,
    num_trajectories: int = 4,
    length: int = 40,
    size: Sequence[int] = (80, 60),
    seed: int = 0,
) -> list[str]:
    """A dataset folder of alternating straight and turning trajectories; returns their names."""
    names = []
    for k in range(num_trajectories):
        position, yaw = straight_line(length, 0.25, yaw=0.3 * k) if k % 2 == 0 else turn(length, 2.0 + k, 0.08)
        name = f"traj_{k:03d}"
        write_synthetic_trajectory(out_dir, name, position, yaw, size, seed)
        names.append(name)
    return names
