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
        assert raw["obs_encoder"] == "convnet-small-2x2" and raw["datasets"][DATASET]["data_folder"] == str(tmp_path / DATASET)


@pytest.mark.parametrize("name", ["cpu_strnet.yaml", "cpu_nomad.yaml"])
def test_presets_resolve_by_name_and_validate(name, tmp_path, monkeypatch):
    from strnet.training.config import load_run_config, preset_names

    assert name in preset_names()
    monkeypatch.chdir(tmp_path)  # no file of that name here: the shipped preset is used
    config = load_run_config(name, [f"datasets.strnet_sim.data_folder={tmp_path}"])
    assert config.policy.obs_encoder == "convnet-small-2x2" and config.policy.trunk_norm == "batch"
    assert config.train.max_minutes == 60 and config.train.distance_bias_init == "auto"
    with pytest.raises(FileNotFoundError, match="cpu_strnet.yaml"):
        load_run_config("cpu_strnt.yaml")


def test_budget_is_validated():
    with pytest.raises(ValueError, match="scenes >= 4"):
        QuickstartBudget(scenes=2)
    with pytest.raises(ValueError, match="train_minutes > 0"):
        QuickstartBudget(train_minutes=0)


def test_budget_needs_a_test_split_of_two_scenes():
    with pytest.raises(ValueError, match="at least 2 scenes"):
        QuickstartBudget(scenes=10, test_fraction=0.1)
    with pytest.raises(ValueError, match="workers >= 1"):
        QuickstartBudget(workers=0)


def test_jobs_write_their_own_logs_and_a_failure_names_its_step(tmp_path):
    from strnet.quickstart import run_jobs

    log = tmp_path / "quickstart.log"
    log.write_text("")
    timings = run_jobs([("help one", ["--help"]), ("help two", ["sim", "--help"])], tmp_path / "logs", log, lanes=2)
    assert set(timings) == {"help one", "help two"} and all(t > 0 for t in timings.values())
    assert "usage: strnet" in (tmp_path / "logs" / "help_one.log").read_text()
    assert "generate" in (tmp_path / "logs" / "help_two.log").read_text()
    assert log.read_text().count("$ strnet") == 2
    with pytest.raises(RuntimeError, match=r"step 'bad' failed \(exit 2\); see .*bad\.log"):
        run_jobs([("bad", ["no-such-command"]), ("help", ["--help"])], tmp_path / "logs", log, lanes=2)
    assert "invalid choice" in (tmp_path / "logs" / "bad.log").read_text()


@pytest.mark.slow
def test_quickstart_runs_end_to_end_on_a_tiny_budget(tmp_path, capsys):
    """The README's main job, cut to seconds of training: every stage runs and the report has every agent."""
    import json

    from strnet.cli import main

    out = tmp_path / "qs"
    assert main(["quickstart", "--out", str(out), "--scenes", "8", "--train-minutes", "0.1", "--episodes", "1",
                 "--test-fraction", "0.25", "--workers", "2"]) == 0
    result = json.loads((out / "comparison.json").read_text())
    assert set(result["tables"]) == {"expert", "random", "strnet", "nomad"}
    expert = {row["env"]: row["success_rate"] for row in result["tables"]["expert"]}
    assert expert == {"indoor": 1.0, "outdoor": 1.0}  # the privileged expert reaches every basic goal
    assert set(result["localisation_top1"]) == {"strnet", "nomad"}
    assert all(0 <= v <= 1 for v in result["localisation_top1"].values())
    assert {"generate", "train strnet", "train nomad", "bench strnet"} <= set(result["timings_s"])
    report = (out / "comparison.md").read_text()
    assert "Localisation top-1" in report and "side by side" in report
    for stage in ("generate", "train_strnet", "train_nomad", "bench_expert"):
        assert (out / "logs" / f"{stage}.log").stat().st_size > 0
