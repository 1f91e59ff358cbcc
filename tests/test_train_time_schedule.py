"""A run bounded by time can decay its lr over its budget (`schedule_over: minutes`): the lr falls from
its peak towards `min_lr` as the minutes are spent, whatever number of steps fits in them, and a
resumed run continues the clock from its checkpoint instead of starting the budget again.

The trainer's clock (time.monotonic) is replaced by one that advances a fixed amount per reading, so
the schedule does not depend on how loaded the machine running the test is."""

from __future__ import annotations

import time

import pytest
from helpers.training import tiny_config, write_tiny_dataset

from strnet.training import checkpoint as ckpt
from strnet.training.config import RunConfig
from strnet.training.loggers import read_metrics
from strnet.training.trainer import train

BUDGET_MIN = 0.1  # 6 s of training on the test's clock
TICK_S = 0.05  # the test clock's advance per reading (the trainer reads it twice per step)


class SteppingClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        self.now += TICK_S
        return self.now


def _lrs(run):
    return [row["value"] for row in read_metrics(run) if row["split"] == "train" and row["metric"] == "lr"]


def test_lr_decays_over_the_time_budget_and_a_resume_continues_the_clock(tmp_path, monkeypatch):
    monkeypatch.setattr(time, "monotonic", SteppingClock())
    data = write_tiny_dataset(tmp_path, num_trajectories=5, length=16, train_frac=0.6)
    mapping = tiny_config("nomad", data, epochs=10_000, warmup=False, max_minutes=BUDGET_MIN, schedule_over="minutes")
    run = train(RunConfig.from_mapping(mapping), run_dir=tmp_path / "run", stop_after=5)
    first = ckpt.load_checkpoint(run)["state"]
    assert first["step"] == 5 and 0 < first["elapsed_s"] < 60 * BUDGET_MIN

    train(RunConfig.from_mapping(mapping), run_dir=run, resume=True)
    state = ckpt.load_checkpoint(run)["state"]
    assert state["elapsed_s"] == pytest.approx(60 * BUDGET_MIN, abs=3 * TICK_S)  # the run's budget, not the invocation's
    lrs = _lrs(run)
    assert len(lrs) == state["step"] == pytest.approx(60 * BUDGET_MIN / (2 * TICK_S), abs=2)
    assert lrs[0] == pytest.approx(1e-3, rel=0.05)
    assert all(a >= b for a, b in zip(lrs, lrs[1:]))  # falls monotonically, across the resume too
    assert lrs[-1] < 0.01 * lrs[0]  # set from the clock a step before the budget's end

    # A run whose budget is spent trains no further step.
    train(RunConfig.from_mapping(mapping), run_dir=run, resume=True)
    assert ckpt.load_checkpoint(run)["state"]["step"] == state["step"]


def test_schedule_over_minutes_needs_a_budget_and_a_known_clock():
    data = {"data_folder": "d", "train": "t", "test": "s"}
    with pytest.raises(ValueError, match="max_minutes"):
        RunConfig.from_mapping(tiny_config("nomad", data, schedule_over="minutes"))
    with pytest.raises(ValueError, match="schedule_over"):
        RunConfig.from_mapping(tiny_config("nomad", data, schedule_over="hours", max_minutes=1))
