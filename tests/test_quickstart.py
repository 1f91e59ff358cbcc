"""The quickstart's pieces: its budget is validated and its training configs are valid runs."""

from __future__ import annotations

import pytest
import yaml

from strnet.quickstart import DATASET, QuickstartBudget, training_config
from strnet.training.config import RunConfig


def test_training_configs_are_valid_runs_on_the_generated_dataset(tmp_path):
    (tmp_path / "data_config.yaml").write_text(yaml.safe_dump({DATASET: {"metric_waypoint_spacing": 0.104}}))
    for arch in ("strnet", "nomad"):
        raw = training_config(arch, tmp_path, QuickstartBudget())
        config = RunConfig.from_mapping(raw, source=f"quickstart {arch}")
        assert config.policy.arch == arch
        assert raw["datasets"][DATASET]["metric_waypoint_spacing"] == 0.104
        assert raw["max_minutes"] == QuickstartBudget().train_minutes


def test_budget_is_validated():
    with pytest.raises(ValueError, match="scenes >= 4"):
        QuickstartBudget(scenes=2)
    with pytest.raises(ValueError, match="train_minutes > 0"):
        QuickstartBudget(train_minutes=0)
