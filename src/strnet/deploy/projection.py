"""Front-view projection of predicted trajectories onto the camera image (the paper's real-world figure).

A pinhole camera at height `camera_height` above the ground and `camera_x_offset` ahead of the robot
centre looks along the robot's x axis. Ground points (x forward, y left, z = 0) in the robot frame map
to camera coordinates X = -y (right), Y = camera_height (down), Z = x - camera_x_offset (forward), then
through the radial/tangential distortion (k1, k2, p1, p2, k3) and the intrinsics (fx, fy, cx, cy).
The camera YAML uses the keys of the reference `data_config.yaml` `camera_metrics` block, at the top
level or under `camera_metrics`, plus an optional `image_size: [width, height]` the intrinsics refer
to (pixel coordinates are rescaled when the drawn image has another size).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

MIN_DEPTH = 0.05  # metres in front of the lens; nearer points are not drawn


@dataclass
class CameraModel:
    fx: float
    fy: float
    cx: float
    cy: float
    camera_height: float = 0.95
    camera_x_offset: float = 0.45
    dist_coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    image_size: tuple[int, int] | None = None  # (width, height) of the calibration
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"CameraModel: focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if self.camera_height <= 0:
            raise ValueError(f"CameraModel: camera_height={self.camera_height} must be positive (metres above the ground)")
        self.dist_coeffs = tuple(float(v) for v in self.dist_coeffs)  # type: ignore[assignment]
        if len(self.dist_coeffs) != 5:
            raise ValueError(f"CameraModel: dist_coeffs needs k1, k2, p1, p2, k3, got {len(self.dist_coeffs)} values")

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "camera config") -> "CameraModel":
        block = data.get("camera_metrics", data)
        matrix = block.get("camera_matrix")
        if not isinstance(matrix, Mapping) or any(k not in matrix for k in ("fx", "fy", "cx", "cy")):
            raise ValueError(f"{source}: needs camera_matrix with fx, fy, cx, cy")
        coeffs = block.get("dist_coeffs") or {}
        size = block.get("image_size")
        return cls(
            fx=float(matrix["fx"]), fy=float(matrix["fy"]), cx=float(matrix["cx"]), cy=float(matrix["cy"]),
            camera_height=float(block.get("camera_height", 0.95)),
            camera_x_offset=float(block.get("camera_x_offset", 0.45)),
            dist_coeffs=tuple(float(coeffs.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2", "k3")),
            image_size=None if size is None else (int(size[0]), int(size[1])),
        )

    @classmethod
    def from_yaml(cls, path: str | Path) -> "CameraModel":
        from strnet.config import read_yaml

        return cls.from_mapping(read_yaml(path), source=str(path))

    @classmethod
    def default_for(cls, width: int, height: int, hfov_deg: float = 90.0, camera_height: float = 0.5) -> "CameraModel":
        """A distortion-free camera with the given horizontal field of view (for simulator frames)."""
        f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
        return cls(fx=f, fy=f, cx=width / 2, cy=height / 2, camera_height=camera_height, camera_x_offset=0.0, image_size=(width, height))


def project_ground_points(points: np.ndarray, camera: CameraModel, image_size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """points (..., 2) metres in the robot frame -> (pixels (..., 2) (u, v), visible (...,) bool).

    `image_size` (width, height) of the image drawn on; pixels are rescaled from the calibration size.
    """
    points = np.asarray(points, dtype=np.float64)
    x, y = points[..., 0], points[..., 1]
    depth = x - camera.camera_x_offset
    visible = depth > MIN_DEPTH
    safe = np.where(visible, depth, 1.0)
    xn, yn = -y / safe, camera.camera_height / safe
    k1, k2, p1, p2, k3 = camera.dist_coeffs
    r2 = xn * xn + yn * yn
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    u, v = camera.fx * xd + camera.cx, camera.fy * yd + camera.cy
    if image_size is not None and camera.image_size is not None:
        u = u * image_size[0] / camera.image_size[0]
        v = v * image_size[1] / camera.image_size[1]
    return np.stack([u, v], axis=-1), visible
