"""Seed ranges: data generation and evaluation never share a scene.

- Data generation (`strnet sim generate`): scene seeds in [0, 1_000_000).
- Evaluation (`strnet bench`): scene seeds in [1_000_000, 2_000_000), laid out as
  1_000_000 + 100_000 * route_block + 50_000 * env_slot + 10 * episode + attempt
  (route_block 0: short routes of `basic`/`adaptation`; 1: long routes of `long_range`/`noisy_subgoal`;
  env_slot 0 indoor, 1 outdoor; attempt < 10 re-draws a scene without a valid route).
"""

from __future__ import annotations

DATA_SEEDS = range(0, 1_000_000)
EVAL_SEEDS = range(1_000_000, 2_000_000)
ENV_SLOTS = {"indoor": 0, "outdoor": 1}
MAX_ATTEMPTS = 10
MAX_EPISODES = 5_000


def eval_scene_seed(route_block: int, env: str, episode: int, attempt: int = 0) -> int:
    """Scene seed of evaluation episode `episode` (see the module docstring for the layout)."""
    if env not in ENV_SLOTS:
        raise KeyError(f"unknown environment {env!r}; known: {', '.join(ENV_SLOTS)}")
    if not 0 <= route_block < 10:
        raise ValueError(f"route_block must be in [0, 10), got {route_block}")
    if not 0 <= episode < MAX_EPISODES:
        raise ValueError(f"episode index must be in [0, {MAX_EPISODES}), got {episode}")
    if not 0 <= attempt < MAX_ATTEMPTS:
        raise ValueError(f"attempt must be in [0, {MAX_ATTEMPTS}), got {attempt}")
    seed = EVAL_SEEDS.start + 100_000 * route_block + 50_000 * ENV_SLOTS[env] + MAX_ATTEMPTS * episode + attempt
    assert seed in EVAL_SEEDS
    return seed


def check_data_seed(seed: int) -> int:
    """Reject a data-generation seed that would reuse an evaluation scene."""
    if seed not in DATA_SEEDS:
        raise ValueError(
            f"data-generation scene seed {seed} is outside [{DATA_SEEDS.start}, {DATA_SEEDS.stop}); "
            f"seeds from {EVAL_SEEDS.start} are reserved for evaluation"
        )
    return seed
