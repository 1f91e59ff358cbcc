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
        assert raw["obs_encoder"] == "convnet-small" and raw["datasets"][DATASET]["data_folder"] == str(tmp_path / DATASET)


@pytest.mark.parametrize("name", ["cpu_strnet.yaml", "cpu_nomad.yaml"])
def test_presets_resolve_by_name_and_validate(name, tmp_path, monkeypatch):
    from strnet.training.config import load_run_config, preset_names

    assert name in preset_names()
    monkeypatch.chdir(tmp_path)  # no file of that name here: the shipped preset is used
    config = load_run_config(name, [f"datasets.strnet_sim.data_folder={tmp_path}"])
    assert config.policy.obs_encoder == "convnet-small" and config.policy.trunk_norm == "batch"
    assert config.train.max_minutes == 60 and config.train.distance_bias_init == "auto"
    with pytest.raises(FileNotFoundError, match="cpu_strnet.yaml"):
        load_run_config("cpu_strnt.yaml")


def test_budget_is_validated():
    with pytest.raises(ValueError, match="scenes >= 4"):
        QuickstartBudget(scenes=2)
    with pytest.raises(ValueError, match="train_minutes > 0"):
        QuickstartBudget(train_minutes=0)
