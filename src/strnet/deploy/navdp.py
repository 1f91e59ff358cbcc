"""The conventions of NavDP's image-goal baseline servers, as pure functions (docs/design.md, "Deployment").

NavDP (InternRobotics/NavDP) evaluates policies through HTTP servers; its NoMaD, ViNT and GNM
baselines (`baselines/*/*_agent.py`) share these conventions, which `strnet serve` reproduces:

- Colour order: the evaluation client JPEG-encodes RGB arrays with OpenCV, which reads the channels as
  BGR, so the file holds red and blue swapped; the server decodes with PIL and swaps them back
  (`CHANNEL_ORDERS`: "bgr" is that convention, "rgb" a client that writes true colours).
- Preprocessing: frames are resized to the model's size without a crop (`observation.prepare_frame`
  with crop "none").
- Scale: waypoints in normalised units times max_v / frame_rate of the server's robot config are
  metres; NavDP's `configs/robot_config.yaml` has max_v 0.8 m/s, frame_rate 3 Hz: 0.2667 m per unit
  (`NAVDP_ROBOT`).
- Trajectory: a cubic spline through the origin and the L waypoints, sampled every 0.1 waypoint
  index: (L * 10 + 1, 2) points, 81 for 8 waypoints (`spline_trajectory`).
- Stop rule (image goal only): trajectories are zeroed when the predicted temporal distance is at
  most 7 (`NAVDP_STOP_DISTANCE`, a constant in those agents; `stop_mask`).
- `all_values` are zeros; 16 trajectories are sampled per environment (`NAVDP_SAMPLES`).
"""

from __future__ import annotations

import numpy as np

from strnet.deploy.robot_config import RobotConfig

CHANNEL_ORDERS = ("bgr", "rgb")
NAVDP_ROBOT = RobotConfig(max_v=0.8, max_w=0.8, frame_rate=3.0)
NAVDP_STOP_DISTANCE = 7.0
NAVDP_SAMPLES = 16
SPLINE_STEP = 0.1


def spline_trajectory(waypoints: np.ndarray, step: float = SPLINE_STEP) -> np.ndarray:
    """Waypoints (..., L, 2) -> (..., round(L / step) + 1, 2): the cubic Hermite spline through the
    origin and the waypoints, knots at indices 0..L, sampled every `step` index.

    Tangents are the secant at the two ends and the mean of the two neighbouring secants inside
    (NavDP's `traj_opt.CubicSplineTorch`). At a knot the spline equals the waypoint.
    """
    waypoints = np.asarray(waypoints, dtype=np.float64)
    if waypoints.ndim < 2 or waypoints.shape[-1] != 2 or waypoints.shape[-2] < 1:
        raise ValueError(f"spline_trajectory: expected waypoints (..., L, 2) with L >= 1, got {waypoints.shape}")
    length = waypoints.shape[-2]
    knots = np.concatenate([np.zeros((*waypoints.shape[:-2], 1, 2)), waypoints], axis=-2)  # (..., L+1, 2)
    secants = np.diff(knots, axis=-2)  # (..., L, 2), knot spacing 1
    tangents = np.concatenate([secants[..., :1, :], (secants[..., 1:, :] + secants[..., :-1, :]) / 2, secants[..., -1:, :]], axis=-2)
    count = int(round(length / step)) + 1
    xs = np.arange(count, dtype=np.float64) * step
    # Segment k covers (k, k+1]; xs = 0 falls in segment 0 (as torch.searchsorted on knots 1..L does).
    segment = np.clip(np.ceil(xs - 1e-9).astype(np.int64) - 1, 0, length - 1)
    t = (xs - segment)[:, None]
    h00, h10, h01, h11 = 1 - 3 * t**2 + 2 * t**3, t - 2 * t**2 + t**3, 3 * t**2 - 2 * t**3, t**3 - t**2
    return (
        h00 * knots[..., segment, :] + h10 * tangents[..., segment, :]
        + h01 * knots[..., segment + 1, :] + h11 * tangents[..., segment + 1, :]
    )


def stop_mask(distances: np.ndarray, stop_distance: float) -> np.ndarray:
    """Predicted distances (B,) -> (B,) 1.0 where the robot keeps going (distance > stop_distance), else 0.0."""
    return (np.asarray(distances, dtype=np.float64) > float(stop_distance)).astype(np.float64)


def swap_channels(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB <-> BGR."""
    return np.ascontiguousarray(image[..., ::-1])
