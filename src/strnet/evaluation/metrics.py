"""Closed-loop navigation metrics (docs/design.md, "Closed-loop benchmark"): pure functions and habitat-style measures.

Pure functions work on plain numbers/arrays and are what the tests check by hand. Measures wrap them
as small objects with `reset(episode)`, `update(step)` and `value()` so the runner stays generic;
they register in `MEASURES`.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from strnet.registry import Registry

MEASURES: Registry = Registry("measure")

FAILURE_REASONS = ("timeout", "stuck", "missed_goal")
NEAR_MISS_FACTOR = 2.0  # a failure that came within this many success radii of the goal is a near miss


def path_length(positions: np.ndarray) -> float:
    """Distance travelled along positions (N, 2)."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    if len(positions) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(positions, axis=0), axis=1).sum())


def reached(distance_to_goal: float, radius: float) -> bool:
    """Within the success radius of the goal."""
    if radius <= 0:
        raise ValueError(f"success radius must be positive, got {radius}")
    return bool(distance_to_goal <= radius)


def episode_outcome(distance_to_goal: float, radius: float, steps: int, max_steps: int, stuck: bool, agent_stopped: bool) -> tuple[bool, str | None]:
    """(success, failure reason): success when the goal radius is reached within the time limit;
    otherwise the failure is a missed goal (the agent declared arrival elsewhere), being stuck, or timeout."""
    if reached(distance_to_goal, radius) and steps <= max_steps:
        return True, None
    if agent_stopped:
        return False, "missed_goal"
    if stuck:
        return False, "stuck"
    return False, "timeout"


def spl(success: bool, shortest: float, taken: float) -> float:
    """Success weighted by path length: success * shortest / max(shortest, taken) (Anderson et al. 2018)."""
    if shortest < 0 or taken < 0:
        raise ValueError(f"path lengths must be >= 0, got shortest={shortest}, taken={taken}")
    if not success:
        return 0.0
    denom = max(shortest, taken)
    return 1.0 if denom == 0 else float(shortest / denom)


def count_onsets(contacts: Sequence[bool]) -> int:
    """Collision events = False -> True transitions of the per-step contact flag."""
    previous = False
    count = 0
    for c in contacts:
        count += int(bool(c) and not previous)
        previous = bool(c)
    return count


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and population std; (nan, nan) for no values."""
    if len(values) == 0:
        return math.nan, math.nan
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std())


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Paper-layout summary of episode records: SR, collisions per episode, path length (successes), SPL."""
    n = len(records)
    if n == 0:
        raise ValueError("cannot summarise zero episodes")
    successes = [r for r in records if r["success"]]
    pl_mean, pl_std = mean_std([r["path_length"] for r in successes])
    failures = {reason: sum(1 for r in records if r.get("failure") == reason) for reason in FAILURE_REASONS}
    return {
        **({"near_misses": near_misses(records)} if all("closest_approach" in r for r in records) else {}),
        "episodes": n,
        "success_rate": len(successes) / n,
        "collisions": float(np.mean([r["collisions"] for r in records])),
        "path_length_mean": pl_mean,
        "path_length_std": pl_std,
        "spl": float(np.mean([r["spl"] for r in records])),
        "failures": failures,
    }


def near_misses(records: Sequence[dict[str, Any]], factor: float = NEAR_MISS_FACTOR) -> int:
    """Failed episodes that came within `factor` success radii of the goal (`closest_approach`), e.g. a
    robot that drove past the goal 0.6 m to its side: the goal was in reach, the last metre was lost."""
    return sum(1 for r in records if not r["success"] and r["closest_approach"] <= factor * r["success_radius"])


@dataclass
class StepRecord:
    """What a measure sees after each control step."""

    position: np.ndarray
    in_contact: bool
    distance_to_goal: float


class Measure(abc.ABC):
    """Base: reset at episode start, update every step, value at the end."""

    name = "measure"

    @abc.abstractmethod
    def reset(self, episode: Any, start: np.ndarray) -> None:
        """Start a new episode."""

    @abc.abstractmethod
    def update(self, step: StepRecord) -> None:
        """Account for one control step."""

    @abc.abstractmethod
    def value(self) -> float:
        """The episode's value of this measure."""


@MEASURES.register("path_length")
class PathLength(Measure):
    name = "path_length"

    def reset(self, episode: Any, start: np.ndarray) -> None:
        self.last = np.asarray(start, dtype=float)[:2].copy()
        self.total = 0.0

    def update(self, step: StepRecord) -> None:
        self.total += float(np.linalg.norm(step.position[:2] - self.last))
        self.last = np.asarray(step.position, dtype=float)[:2].copy()

    def value(self) -> float:
        return self.total


@MEASURES.register("collisions")
class Collisions(Measure):
    name = "collisions"

    def reset(self, episode: Any, start: np.ndarray) -> None:
        self.previous = False
        self.count = 0

    def update(self, step: StepRecord) -> None:
        self.count += int(step.in_contact and not self.previous)
        self.previous = bool(step.in_contact)

    def value(self) -> float:
        return float(self.count)


@MEASURES.register("distance_to_goal")
class DistanceToGoal(Measure):
    name = "distance_to_goal"

    def reset(self, episode: Any, start: np.ndarray) -> None:
        self.distance = float(np.linalg.norm(np.asarray(start)[:2] - np.asarray(episode.goal)[:2]))

    def update(self, step: StepRecord) -> None:
        self.distance = step.distance_to_goal

    def value(self) -> float:
        return self.distance


@MEASURES.register("closest_approach")
class ClosestApproach(DistanceToGoal):
    """The smallest distance to the goal over the episode, its start included."""

    name = "closest_approach"

    def update(self, step: StepRecord) -> None:
        self.distance = min(self.distance, step.distance_to_goal)


@MEASURES.register("success")
class Success(Measure):
    """1 once the robot has come within the task's success radius."""

    name = "success"

    def reset(self, episode: Any, start: np.ndarray) -> None:
        self.radius = episode.success_radius
        self.hit = reached(float(np.linalg.norm(np.asarray(start)[:2] - np.asarray(episode.goal)[:2])), self.radius)

    def update(self, step: StepRecord) -> None:
        self.hit = self.hit or reached(step.distance_to_goal, self.radius)

    def value(self) -> float:
        return float(self.hit)


@MEASURES.register("spl")
class SPL(Measure):
    name = "spl"

    def reset(self, episode: Any, start: np.ndarray) -> None:
        self.shortest = episode.shortest_path
        self.success = Success()
        self.length = PathLength()
        self.success.reset(episode, start)
        self.length.reset(episode, start)

    def update(self, step: StepRecord) -> None:
        self.success.update(step)
        self.length.update(step)

    def value(self) -> float:
        return spl(bool(self.success.value()), self.shortest, self.length.value())


def build_measures(names: Sequence[str] | None = None) -> dict[str, Measure]:
    """Fresh measure objects by name (all registered measures by default)."""
    return {name: MEASURES.build(name) for name in (names or MEASURES.names())}
