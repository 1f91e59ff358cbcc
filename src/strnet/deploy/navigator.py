"""The navigation and exploration loop, stateful and framework-free (docs/design.md, "Deployment").

`Navigator.reset(goal)` takes a `Topomap`, a goal image or None (explore with the goal masked);
`Navigator.step(frame)` appends the camera frame to the context and returns a `Decision`.

Reference semantics (visualnav-transformer `deployment/src/navigate.py`, `explore.py`):
- topomap: the context is encoded against the nodes `closest - radius .. closest + radius` (clipped to
  the map); the arg-min of the predicted distances is the new closest node; the subgoal is that node,
  or the next node of the window when its distance is below `close_threshold`; `reached` when the
  closest node is the last node. (The reference window reaches one node further ahead, to
  closest + radius + 1; we use the symmetric window, docs/design.md section 11.)
- a known closest node (`step(frame, closest_node=k)`, e.g. the benchmark's oracle localisation from
  the simulator's pose) replaces the arg-min: the window is centred on it and the subgoal is the
  next node, so the distance head chooses nothing (its distances are still computed and returned).
- goal image: the same with a one-node map; `reached` when the predicted distance is below
  `goal_threshold`.
- `arrival_threshold` (our option; None is the reference): a topomap's `reached` also needs the last
  node's predicted distance below it, the goal image's rule applied to the last node. The reference's
  rule stops wherever the arg-min first lands on the last node, which with a window of 2 * radius + 1
  nodes can be up to `radius` nodes short of the goal.
- `arrival_confirmations` (our option; 1 is the reference): arrival needs the arrival rule (the topomap's
  or the goal image's) to hold at this many consecutive decisions; until then the robot keeps
  following the subgoal. Arrival is the one decision that cannot be taken back, so one misread frame
  that puts the arg-min on the last node from a few nodes short ends the run there.
- `backtrack` (our option; None is the reference): with the distance head localising on a topomap, the
  window reaches at most this many nodes behind the furthest node localised so far (it still reaches
  `radius` ahead). The reference's window reaches `radius` nodes behind the last closest node, so one
  frame that the head misreads (the robot facing a wall, or away from the route) can move the closest
  node several nodes back, the subgoal behind the robot, and the robot turns round. A given closest
  node (the oracle's) is never held back.
- `lookahead` (our option; 0 is the reference): a topomap's subgoal moves that many nodes further,
  clipped to the window, so that on a dense map the goal image the policy follows is as far ahead as
  the goals it was trained to act on.
- explore: the goal is masked (NoMaD's key padding; STRNet's learned null token, our extension) with
  an all-zero goal image in place of the reference's random one (it is masked out either way).
- `num_samples` trajectories are sampled from the subgoal's condition; waypoint `waypoint_index` of
  sample 0 is followed; waypoints are scaled from normalised units to metres by max_v / frame_rate.
  `sample_choice="mean"` (our option; the reference follows sample 0) follows the waypoint of the
  samples' mean instead: one sample is a draw from the policy's whole conditional distribution, so
  when that distribution is broad the robot's heading jitters by its full width from step to step.
- `guidance` (our option; 1 is the reference): classifier-free guidance of the denoiser. Each noise
  prediction becomes eps_masked + guidance * (eps_goal - eps_masked), eps_masked being the prediction
  from the same context with the goal masked (the condition the policy explores with, which training
  with `goal_mask_prob` > 0 teaches). Above 1 the samples move further in the direction the goal moves
  them; it costs one more goal-trunk pass and twice the UNet evaluations per step. DDPM policies
  that can mask their goal (STRNet, NoMaD), PyTorch backend.
- the reference waits until the context holds c + 1 frames; `pad_context=True` instead repeats the
  first frame, so that a decision comes back from the first step (what the NavDP harness expects).

`mode` selects how the condition is computed, all three giving the same decisions:
- "cached": each frame through the observation trunk once (FrameFeatureCache), the (c+1, D) tokens
  shared by all candidates, the goal trunk once per candidate in one batch, then `fuse`;
- "uncached": the same operations, but every context frame re-encoded for every candidate at every
  step (frame by frame, so the arithmetic is identical to "cached" and decisions match bit for bit);
- "reference": the reference's single `encode` call on the context stacked once per candidate.
  Batched convolutions round differently from single-frame ones, so "reference" matches the other two
  to float tolerance (about 1e-5), not bit for bit.
"cached" and "uncached" sample with the backend's `sample` (PyTorch: the CachedSampler of cached_sampler.py,
FiLM biases once per control step), "reference" with `sample_reference` (the condition repeated per
trajectory, as the reference runs it); the two agree to float rounding.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from strnet.deploy.feature_cache import FrameFeatureCache
from strnet.deploy.observation import CROPS, prepare_frame
from strnet.deploy.robot_config import RobotConfig

MODES = ("cached", "uncached", "reference")
SAMPLE_CHOICES = ("first", "mean")


def _is_count(value: Any, minimum: int) -> bool:
    """An int (not a bool) of at least `minimum`."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= minimum


@dataclass
class NavigatorConfig:
    """Deployment arguments of the reference navigate.py plus the robot.yaml keys."""

    radius: int = 4
    close_threshold: float = 3.0
    goal_threshold: float | None = None  # image-goal stop distance; None means close_threshold
    arrival_threshold: float | None = None  # topomap: arrival also needs the last node's distance below it
    arrival_confirmations: int = 1  # arrival needs its rule to hold at this many consecutive decisions
    lookahead: int = 0  # topomap: the subgoal this many nodes beyond the reference's (clipped to the window)
    backtrack: int | None = None  # topomap: the window at most this many nodes behind the furthest closest node
    waypoint_index: int = 2
    num_samples: int = 8
    sample_choice: str = "first"  # SAMPLE_CHOICES: sample 0 as the reference, or the samples' mean
    guidance: float = 1.0  # classifier-free guidance of the denoiser by the goal (1: none, the reference)
    pad_context: bool = False
    mode: str = "cached"
    crop: str = "4:3"  # observation.CROPS: "4:3" as in training, "none" as the reference deploys
    robot: RobotConfig = field(default_factory=RobotConfig)

    def __post_init__(self) -> None:
        if isinstance(self.robot, dict):
            self.robot = RobotConfig.from_mapping(self.robot)
        if not isinstance(self.radius, int) or self.radius < 0:
            raise ValueError(f"NavigatorConfig: radius={self.radius!r} must be an integer >= 0")
        if not _is_count(self.arrival_confirmations, 1):
            raise ValueError(f"NavigatorConfig: arrival_confirmations={self.arrival_confirmations!r} must be an integer >= 1")
        if not _is_count(self.lookahead, 0):
            raise ValueError(f"NavigatorConfig: lookahead={self.lookahead!r} must be an integer >= 0")
        if self.backtrack is not None and not _is_count(self.backtrack, 0):
            raise ValueError(f"NavigatorConfig: backtrack={self.backtrack!r} must be an integer >= 0, or None")
        if isinstance(self.close_threshold, bool) or not isinstance(self.close_threshold, (int, float)) or self.close_threshold < 0:
            raise ValueError(f"NavigatorConfig: close_threshold={self.close_threshold!r} must be a number >= 0")
        for key in ("goal_threshold", "arrival_threshold"):
            value = getattr(self, key)
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0):
                raise ValueError(f"NavigatorConfig: {key}={value!r} must be a number >= 0, or None")
        guidance = self.guidance
        if isinstance(guidance, bool) or not isinstance(guidance, (int, float)) or not 0 <= guidance < float("inf"):
            raise ValueError(f"NavigatorConfig: guidance={self.guidance!r} must be a finite number >= 0 (1: no guidance)")
        if not isinstance(self.num_samples, int) or self.num_samples < 1:
            raise ValueError(f"NavigatorConfig: num_samples={self.num_samples!r} must be an integer >= 1")
        if not isinstance(self.waypoint_index, int) or self.waypoint_index < 0:
            raise ValueError(f"NavigatorConfig: waypoint_index={self.waypoint_index!r} must be an integer >= 0")
        if self.sample_choice not in SAMPLE_CHOICES:
            raise ValueError(f"NavigatorConfig: sample_choice={self.sample_choice!r} is not one of {SAMPLE_CHOICES}")
        if self.mode not in MODES:
            raise ValueError(f"NavigatorConfig: mode={self.mode!r} is not one of {MODES}")
        if self.crop not in CROPS:
            raise ValueError(f"NavigatorConfig: crop={self.crop!r} is not one of {CROPS}")

    @classmethod
    def from_robot_yaml(cls, path: str | Path | None, **args: Any) -> "NavigatorConfig":
        robot = RobotConfig.from_yaml(path) if path is not None else RobotConfig()
        return cls(robot=robot, **args)

    def to_dict(self) -> dict[str, Any]:
        data = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "robot"}
        return {**data, "robot": self.robot.to_dict()}


@dataclass
class Decision:
    """One control decision. Trajectories and the waypoint are in metres in the robot frame (x forward, y left)."""

    step: int
    ready: bool
    task: str  # "topomap", "image_goal" or "explore"
    waypoint: np.ndarray | None = None  # (2,)
    trajectories: np.ndarray | None = None  # (num_samples, L, 2); sample 0 (or their mean) is followed
    distances: np.ndarray | None = None  # (K,) predicted temporal distances over the window
    window: tuple[int, int] | None = None  # first and last node of the window, inclusive
    closest_node: int | None = None
    subgoal: int | None = None
    reached: bool = False

    def to_dict(self) -> dict[str, Any]:
        def plain(value: Any) -> Any:
            if isinstance(value, np.ndarray):
                return np.round(value.astype(np.float64), 6).tolist()
            if isinstance(value, tuple):
                return list(value)
            return value

        return {f.name: plain(getattr(self, f.name)) for f in dataclasses.fields(self)}


class Navigator:
    """Stateful goal-image navigation / exploration over a backend (TorchBackend or OnnxBackend)."""

    def __init__(self, backend, config: NavigatorConfig | None = None, seed: int | None = 0, subgoal_hook=None) -> None:
        """`subgoal_hook(node, num_nodes) -> node` may perturb the chosen subgoal node of a topomap
        (the benchmark's noisy-subgoal task); a node outside the localisation window is clipped to it,
        since conditions exist only for the window's nodes."""
        self.backend = backend
        self.subgoal_hook = subgoal_hook
        self.config = config or NavigatorConfig()
        if self.config.waypoint_index >= backend.len_traj_pred:
            raise ValueError(
                f"NavigatorConfig: waypoint_index={self.config.waypoint_index} but the policy predicts "
                f"{backend.len_traj_pred} waypoints"
            )
        if self.config.guidance != 1 and not getattr(backend, "can_guide", False):
            raise ValueError(
                f"NavigatorConfig: guidance={self.config.guidance} needs a DDPM policy that can mask its goal (strnet, "
                f"nomad) behind the PyTorch backend; the {backend.arch} policy on the {backend.name} backend cannot guide"
            )
        self.cache = FrameFeatureCache(backend.context_size + 1)
        self.generator = backend.make_generator(seed)
        self.task = "explore"
        self.goal_frames: np.ndarray | None = None  # (N, 3, H, W) model inputs of the nodes / goal
        self.topomap = None
        self.closest_node = 0
        self.furthest_node = 0  # the furthest closest node of this goal, for `backtrack`
        self.arrival_streak = 0  # consecutive decisions at which the arrival rule held, for `arrival_confirmations`
        self.steps = 0
        self.last_timings: dict[str, float] = {}  # seconds of the last step: "localise", "sample"
        self.reset(None)

    # ---------------------------------------------------------------------------------------------
    # Goals

    def set_goal(self, goal: Any, start_node: int = 0) -> None:
        """Change the goal (Topomap, goal image or None to explore) and keep the frame context."""
        from strnet.deploy.topomap import Topomap

        size = self.backend.image_size
        self.topomap = None
        self.goal = goal
        if goal is None:
            # ViNT cannot explore: it waits for a goal, and step() says so.
            self.task = "explore" if self.backend.can_mask_goal else "none"
            self.goal_frames = None
        elif isinstance(goal, Topomap):
            if not 0 <= start_node <= goal.last_node:
                raise ValueError(f"start_node={start_node} is outside the topomap's nodes 0..{goal.last_node}")
            self.task, self.topomap = "topomap", goal
            self.goal_frames = np.stack([prepare_frame(img, size, f"topomap node {i}", self.config.crop) for i, img in enumerate(goal.images)])
        else:
            self.task = "image_goal"
            self.goal_frames = prepare_frame(goal, size, "goal image", self.config.crop)[None]
        self.closest_node = self.furthest_node = int(start_node)
        self.arrival_streak = 0

    def reset(self, goal: Any = None, start_node: int = 0, seed: int | None = None) -> None:
        """Clear the frame context and set the goal; a seed also re-seeds the sampler."""
        self.cache.clear()
        self.steps = 0
        if seed is not None:
            self.generator = self.backend.make_generator(seed)
        self.set_goal(goal, start_node)

    # ---------------------------------------------------------------------------------------------
    # The control step

    def step(self, frame: Any, closest_node: int | None = None) -> Decision:
        """Add the newest camera frame (PIL, (H, W, 3) uint8, or encoded bytes) and decide.

        `closest_node` (topomap only): the closest node known from elsewhere, used instead of the
        distance head's arg-min; the subgoal is then the next node.
        """
        decision, cond, subgoal_index, started = self._localise(frame, closest_node)
        if not decision.ready:
            return decision
        localised = time.perf_counter()
        config = self.config
        sample = self.backend.sample_reference if config.mode == "reference" else self.backend.sample
        # A backend whose policy samples from the context frames (NaviBridger's cVAE prior) gets them, stacked;
        # a guided sampler gets the goal-masked condition (exploring, the condition is the masked one already).
        extra = {}
        if getattr(self.backend, "sampling_reads_frames", False):
            context = self.cache.frames()
            extra["obs_img"] = context.reshape(1, -1, *context.shape[2:])
        if config.guidance != 1 and self.task != "explore":
            extra["masked"] = self._condition(self.goal_frames_for_explore(), masked=True)
            extra["guidance"] = config.guidance
        samples = sample(cond[subgoal_index : subgoal_index + 1], config.num_samples, self.generator, **extra)
        self.last_timings = {"localise": localised - started, "sample": time.perf_counter() - localised}
        trajectories = samples * config.robot.metres_per_unit
        followed = trajectories[0] if config.sample_choice == "first" else trajectories.mean(axis=0)
        return dataclasses.replace(decision, waypoint=followed[config.waypoint_index].copy(), trajectories=trajectories)

    def localise(self, frame: Any, closest_node: int | None = None) -> Decision:
        """Add the newest frame and localise as `step` does (closest node, window distances, subgoal,
        arrival), without sampling an action: the decision's waypoint and trajectories stay None. For a
        robot that something else drives (a teleoperator, the benchmark's expert), to see where the
        distance head places it on the map; the next `step` goes on from this closest node."""
        return self._localise(frame, closest_node)[0]

    def _localise(self, frame: Any, closest_node: int | None) -> tuple[Decision, np.ndarray | None, int, float]:
        """Push the frame and localise. -> (decision without actions, the window's conditions, the
        subgoal's index in the window, the start time of the localisation)."""
        config = self.config
        if self.task == "none":
            raise ValueError(f"{self.backend.arch} cannot explore (no goal masking): call reset(topomap or goal image) first")
        if closest_node is not None:
            if self.task != "topomap" or not 0 <= closest_node <= self.topomap.last_node:
                last = self.topomap.last_node if self.topomap is not None else None
                raise ValueError(f"closest_node={closest_node} needs a topomap goal with that node (task {self.task!r}, last node {last})")
            self.closest_node = int(closest_node)
        array = prepare_frame(frame, self.backend.image_size, f"frame {self.steps}", config.crop)
        self.cache.push(array, self.backend.encode_observations if config.mode == "cached" else _no_features)
        step = self.steps
        self.steps += 1
        if not self.cache.full:
            if not config.pad_context:
                return Decision(step=step, ready=False, task=self.task, closest_node=self._closest_or_none()), None, 0, 0.0
            self.cache.pad_to_capacity()

        started = time.perf_counter()
        if self.task == "explore":
            cond = self._condition(self.goal_frames_for_explore(), masked=True)
            distances, window, subgoal_index, subgoal, reached = None, None, 0, None, False
        else:
            start, end = self._window(held_back=closest_node is None)
            cond = self._condition(self.goal_frames[start : end + 1], masked=False)
            distances = self.backend.predict_distance(cond)
            if closest_node is None:
                best = int(np.argmin(distances))
                subgoal_index = min(best + int(distances[best] < config.close_threshold), len(distances) - 1)
            else:
                best = self.closest_node - start
                subgoal_index = min(best + 1, len(distances) - 1)
            subgoal_index = min(subgoal_index + config.lookahead, len(distances) - 1)
            if self.subgoal_hook is not None and self.task == "topomap":
                node = int(self.subgoal_hook(start + subgoal_index, len(self.goal_frames)))
                subgoal_index = min(max(node - start, 0), end - start)
            self.closest_node = start + best
            self.furthest_node = max(self.furthest_node, self.closest_node) if closest_node is None else self.closest_node
            window, subgoal = (start, end), start + subgoal_index
            if self.task == "topomap":
                reached = self.closest_node == self.topomap.last_node
                if reached and config.arrival_threshold is not None:
                    reached = bool(distances[self.topomap.last_node - start] < config.arrival_threshold)
            else:
                threshold = config.goal_threshold if config.goal_threshold is not None else config.close_threshold
                reached = bool(distances[0] < threshold)
            self.arrival_streak = self.arrival_streak + 1 if reached else 0
            reached = self.arrival_streak >= config.arrival_confirmations
        decision = Decision(step=step, ready=True, task=self.task, distances=distances, window=window,
                            closest_node=self._closest_or_none(), subgoal=subgoal, reached=bool(reached))
        return decision, cond, subgoal_index, started

    def goal_frames_for_explore(self) -> np.ndarray:
        """The stand-in goal image of exploration, (1, 3, H, W) zeros (masked out by the policy)."""
        w, h = self.backend.image_size
        return np.zeros((1, 3, h, w), dtype=np.float32)

    def _closest_or_none(self) -> int | None:
        return self.closest_node if self.task != "explore" else None

    def _window(self, held_back: bool = False) -> tuple[int, int]:
        """The nodes searched: `radius` either side of the closest node, clipped to the map; `held_back`
        (the distance head localises) and `backtrack` set: no further back than `backtrack` nodes behind
        the furthest closest node."""
        last = len(self.goal_frames) - 1
        radius, backtrack = self.config.radius, self.config.backtrack
        start = max(self.closest_node - radius, 0)
        if held_back and backtrack is not None:
            start = max(start, self.furthest_node - backtrack)
        return start, min(self.closest_node + radius, last)

    def _condition(self, goals: np.ndarray, masked: bool) -> np.ndarray:
        """goals (K, 3, H, W) -> condition vectors (K, D') of the current context against each goal."""
        backend, k = self.backend, goals.shape[0]
        mask = None
        if backend.can_mask_goal:
            mask = np.full((k,), 1 if masked else 0, dtype=np.int64)
        frames = self.cache.frames()
        recent = frames[-backend.goal_frames :]  # what the goal trunk sees beside each goal
        current = np.repeat(recent.reshape(1, -1, *frames.shape[2:]), k, axis=0)
        if self.config.mode == "reference":
            obs_img = frames.reshape(1, -1, *frames.shape[2:]).repeat(k, axis=0)
            return backend.encode(obs_img, goals, mask)
        if self.config.mode == "cached":
            tokens = np.repeat(self.cache.tokens()[None], k, axis=0)
        else:
            tokens = np.stack([np.concatenate([backend.encode_observations(f[None]) for f in frames]) for _ in range(k)])
        goal_tokens = backend.encode_goals(current, goals)
        return backend.fuse(tokens, goal_tokens, mask)


def _no_features(frames: np.ndarray) -> np.ndarray:
    """Feature stand-in for the modes that re-encode frames themselves."""
    return np.zeros((frames.shape[0], 0), dtype=np.float32)
