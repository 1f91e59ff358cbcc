"""A learned strnet policy as a benchmark agent: the deployment loop of DESIGN.md section 6.

Per control step: push the frame into a queue of the last `context_size + 1` frames (the first frame
repeats until the queue fills); encode the context against topological-map nodes closest-r..closest+r;
the arg-min predicted distance becomes the closest node, and the subgoal is that node or the next one
when its distance is below `close_threshold`; the subgoal index may be perturbed (noisy_subgoal task);
sample `num_samples` action sequences for the subgoal, take waypoint `waypoint_index` of sample 0,
scale it by max_v / frame_rate metres per unit and turn it into (v, w) with the PD rule. The goal is
declared reached when the closest node is the last one.

The loop is written here against the public policy API (`encode`, `predict_distance`,
`sample_actions`, `config.context_size`, `config.image_size`) because `strnet.deploy` did not exist
when the benchmark was written; frames get the training-time preprocessing (centre crop to 4:3,
resize to the policy's image size, ImageNet normalisation).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from strnet.evaluation.agents import Agent, EpisodeInfo, SubgoalNoise

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


@dataclass(frozen=True)
class NavigationConfig:
    """Deployment knobs (reference defaults): search radius r, close threshold (frames), samples, waypoint index."""

    radius: int = 4
    close_threshold: float = 3.0
    num_samples: int = 8
    waypoint_index: int = 2

    def __post_init__(self) -> None:
        if self.radius < 1 or self.close_threshold < 0 or self.num_samples < 1 or self.waypoint_index < 0:
            raise ValueError(f"invalid navigation config {self}")


def preprocess_frame(frame: np.ndarray, image_size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, h, w) float32: centre crop to 4:3, resize to image_size (w, h), ImageNet-normalise."""
    from PIL import Image

    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"frame must be (H, W, 3), got shape {frame.shape}")
    h, w = frame.shape[:2]
    if w / h > 4 / 3:
        cw = int(round(h * 4 / 3))
        frame = frame[:, (w - cw) // 2 : (w - cw) // 2 + cw]
    elif w / h < 4 / 3:
        ch = int(round(w * 3 / 4))
        frame = frame[(h - ch) // 2 : (h - ch) // 2 + ch]
    image = Image.fromarray(frame.astype(np.uint8)).resize(tuple(int(v) for v in image_size), Image.BILINEAR)
    array = np.asarray(image, dtype=np.float32) / 255.0
    return ((array - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1).copy()


def pd_command(waypoint: np.ndarray, frame_rate: float, max_v: float, max_w: float, eps: float = 1e-8) -> tuple[float, float]:
    """Reference PD rule: v = dx / DT, w = atan(dy / dx) / DT; a pure turn when dx ~ 0; clipped."""
    dx, dy = float(waypoint[0]), float(waypoint[1])
    dt = 1.0 / frame_rate
    if abs(dx) < eps and abs(dy) < eps:
        v, w = 0.0, 0.0
    elif abs(dx) < eps:
        v, w = 0.0, math.copysign(math.pi / (2 * dt), dy)
    else:
        v, w = dx / dt, math.atan(dy / dx) / dt
    return float(np.clip(v, 0.0, max_v)), float(np.clip(w, -max_w, max_w))


def load_policy(spec: str, arch: str | None = None, device: str = "cpu"):
    """A policy from a reference checkpoint file (`strnet.load_official`) or a strnet checkpoint folder
    (`config.yaml` with the architecture and YAML config keys, plus `*.safetensors` weights)."""
    import strnet

    path = Path(spec)
    if not path.exists():
        raise FileNotFoundError(f"policy checkpoint {spec} does not exist (or use --policy expert|random)")
    if path.is_dir():
        import yaml
        from safetensors.torch import load_file

        config_path = path / "config.yaml"
        if not config_path.exists():
            raise FileNotFoundError(f"checkpoint folder {path} has no config.yaml")
        config = yaml.safe_load(config_path.read_text()) or {}
        model_cfg = config.get("model", config)
        arch = arch or model_cfg.get("arch") or model_cfg.get("model_type")
        if arch is None:
            raise KeyError(f"{config_path}: no 'arch' (or 'model_type'); pass --arch")
        weights = sorted(path.glob("*.safetensors"))
        if not weights:
            raise FileNotFoundError(f"checkpoint folder {path} has no *.safetensors weights")
        preferred = [w for w in weights if "ema" in w.name] or weights
        keys = {k: v for k, v in model_cfg.items() if k not in ("arch", "model_type")}
        policy = strnet.build_policy(arch, **keys)
        policy.load_state_dict(load_file(str(preferred[0])))
    else:
        policy = strnet.load_official(str(path), arch)
    return policy.to(device).eval()


class PolicyAgent(Agent):
    """Drives a strnet policy through the episode's topological map (DESIGN.md section 6)."""

    def __init__(self, policy, navigation: NavigationConfig = NavigationConfig(), device: str = "cpu"):
        super().__init__()
        self.policy = policy
        self.navigation = navigation
        self.device = device
        self.context_size = int(policy.config.context_size)
        self.image_size = tuple(policy.config.image_size)

    def _tensor(self, arrays: list[np.ndarray]):
        import torch

        return torch.from_numpy(np.stack(arrays)).to(self.device)

    def reset(self, info: EpisodeInfo) -> None:
        import torch

        super().reset(info)
        if not info.node_images:
            raise ValueError("PolicyAgent needs topological-map node images in EpisodeInfo.node_images")
        self.robot = info.robot
        self.nodes = self._tensor([preprocess_frame(img, self.image_size) for img in info.node_images])
        self.context: deque = deque(maxlen=self.context_size + 1)
        self.closest = 0
        self.noise = SubgoalNoise(info.task.subgoal_noise_prob, info.task.subgoal_noise_max, np.random.default_rng([info.seed, 17]))
        self.generator = torch.Generator(device=self.device).manual_seed(int(info.seed))
        self.last_waypoints = None

    def act(self, observation: dict[str, Any]) -> tuple[float, float]:
        import torch

        frame = preprocess_frame(observation["rgb"], self.image_size)
        if not self.context:
            for _ in range(self.context_size):
                self.context.append(frame)
        self.context.append(frame)
        last = len(self.nodes) - 1
        nav = self.navigation
        with torch.no_grad():
            obs = self._tensor([np.concatenate(list(self.context), axis=0)])  # (1, 3 (c+1), h, w), oldest first
            start, end = max(self.closest - nav.radius, 0), min(self.closest + nav.radius, last)
            goals = self.nodes[start : end + 1]
            mask = torch.zeros(len(goals), dtype=torch.long, device=self.device)
            cond = self.policy.encode(obs.expand(len(goals), -1, -1, -1), goals, mask)
            dists = self.policy.predict_distance(cond).reshape(-1).float().cpu().numpy()
            best = int(np.argmin(dists))
            self.closest = start + best
            subgoal = min(self.closest + int(dists[best] < nav.close_threshold), last)
            subgoal = self.noise(subgoal, len(self.nodes))
            actions = self.policy.sample_actions(obs, self.nodes[subgoal : subgoal + 1], num_samples=nav.num_samples,
                                                 goal_mask=torch.zeros(1, dtype=torch.long, device=self.device),
                                                 generator=self.generator)
        waypoints = actions[0, 0].float().cpu().numpy() * (self.robot.max_v / self.robot.frame_rate)
        self.last_waypoints = waypoints
        if self.closest == last:
            self.done = True
        return pd_command(waypoints[nav.waypoint_index], self.robot.frame_rate, self.robot.max_v, self.robot.max_w)
