"""Metric functions and measures against hand-worked cases."""

import math

import numpy as np
import pytest

from strnet.evaluation.metrics import (MEASURES, StepRecord, build_measures, count_onsets, episode_outcome, mean_std,
                                       near_misses, path_length, spl, summarize)


def test_spl_hand_worked():
    assert spl(True, 10.0, 12.5) == pytest.approx(0.8)
    assert spl(True, 10.0, 8.0) == 1.0  # stopping inside the radius before the goal is not penalised
    assert spl(False, 10.0, 10.0) == 0.0
    assert spl(True, 0.0, 0.0) == 1.0
    with pytest.raises(ValueError):
        spl(True, -1.0, 1.0)


def test_path_length_onsets_mean_std():
    assert path_length(np.array([[0, 0], [3, 4], [3, 0]])) == pytest.approx(9.0)
    assert path_length(np.zeros((1, 2))) == 0.0
    assert count_onsets([True, True, False, True, False, True, True]) == 3
    assert mean_std([2.0, 4.0]) == (3.0, 1.0)
    assert all(math.isnan(v) for v in mean_std([]))


def test_episode_outcome():
    assert episode_outcome(0.4, 0.5, 10, 20, stuck=False, agent_stopped=False) == (True, None)
    assert episode_outcome(2.0, 0.5, 20, 20, stuck=False, agent_stopped=False) == (False, "timeout")
    assert episode_outcome(2.0, 0.5, 8, 20, stuck=True, agent_stopped=False) == (False, "stuck")
    assert episode_outcome(2.0, 0.5, 8, 20, stuck=False, agent_stopped=True) == (False, "missed_goal")


def test_summarize_hand_worked():
    records = [
        {"success": True, "path_length": 10.0, "collisions": 0, "spl": 1.0, "failure": None},
        {"success": True, "path_length": 14.0, "collisions": 2, "spl": 0.5, "failure": None},
        {"success": False, "path_length": 30.0, "collisions": 1, "spl": 0.0, "failure": "stuck"},
        {"success": False, "path_length": 3.0, "collisions": 0, "spl": 0.0, "failure": "timeout"},
    ]
    s = summarize(records)
    assert s["success_rate"] == 0.5
    assert s["collisions"] == 0.75
    assert (s["path_length_mean"], s["path_length_std"]) == (12.0, 2.0)  # successes only
    assert s["spl"] == 0.375
    assert s["failures"] == {"timeout": 1, "stuck": 1, "missed_goal": 0}
    assert "near_misses" not in s  # records of older runs carry no closest approach


def test_near_misses_are_failures_that_came_within_two_success_radii():
    base = {"path_length": 5.0, "collisions": 0, "spl": 0.0, "success_radius": 0.5}
    records = [
        {**base, "success": True, "spl": 1.0, "failure": None, "closest_approach": 0.3},
        {**base, "success": False, "failure": "timeout", "closest_approach": 0.6},  # drove past 0.6 m to the side
        {**base, "success": False, "failure": "missed_goal", "closest_approach": 1.0},  # exactly two radii
        {**base, "success": False, "failure": "stuck", "closest_approach": 1.01},
    ]
    assert near_misses(records) == 2 and near_misses(records, factor=1.5) == 1
    assert summarize(records)["near_misses"] == 2


def test_measures_follow_an_episode():
    class Ep:
        goal = np.array([3.0, 0.0, 0.0])
        success_radius = 0.5
        shortest_path = 2.0

    measures = build_measures()
    assert set(measures) == set(MEASURES.names()) >= {"success", "spl", "collisions", "path_length", "distance_to_goal"}
    start = np.zeros(3)
    for m in measures.values():
        m.reset(Ep, start)
    for x, contact in [(1.0, False), (1.0, True), (1.0, True), (2.0, False), (2.6, True)]:
        step = StepRecord(position=np.array([x, 0.0, 0.0]), in_contact=contact, distance_to_goal=abs(3.0 - x))
        for m in measures.values():
            m.update(step)
    assert measures["success"].value() == 1.0
    assert measures["path_length"].value() == pytest.approx(2.6)
    assert measures["collisions"].value() == 2.0
    assert measures["spl"].value() == pytest.approx(2.0 / 2.6)
    assert measures["distance_to_goal"].value() == pytest.approx(0.4)
    assert measures["closest_approach"].value() == pytest.approx(0.4)
