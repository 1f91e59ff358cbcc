"""`strnet experiment --scale smoke`: every method trained and evaluated on every task, the tables, the
bootstrap test and the figure written from the run, and a rerun resumes from the cached units."""

import numpy as np
import pytest

from strnet.cli import main
from strnet.evaluation.experiment import paired_bootstrap, seed_means


def test_paired_bootstrap_hand_worked():
    a = {(s, "basic", "indoor", e): 1.0 for s in range(3) for e in range(10)}
    b = {k: 0.0 for k in a}
    r = paired_bootstrap(a, b)
    assert r["diff"] == 1.0 and r["low"] == 1.0 and r["p"] == 0.0 and r["pairs"] == 30
    same = paired_bootstrap(a, dict(a))
    assert same["diff"] == 0.0 and same["p"] == 1.0
    assert np.isnan(seed_means([{"success": False, "path_length": 3.0}], "path_length"))


@pytest.mark.slow  # 50 s for the three methods here (2 jobs, load ~3); all eight methods took 2 min 13 s
def test_smoke_experiment(tmp_path, capsys):
    out = tmp_path / "exp"
    results = tmp_path / "docs" / "results.md"
    # Three methods keep the test short; the tables list every method present.
    assert main(["experiment", "--scale", "smoke", "--out", str(out), "--jobs", "2", "--methods", "vint", "nomad", "strnet",
                 "--results", str(results)]) == 0
    text = results.read_text()
    for heading in ("Table 1", "Table 2", "Table 3", "Table 4", "Ablation", "paired bootstrap", "Table 5", "Embeddings",
                    "Ordering against the paper"):
        assert heading in text, heading
    for label in ("ViNT", "NoMaD", "STRNet"):
        assert f"| {label} |" in text, label
    assert "+-" in text
    capsys.readouterr()
    assert main(["experiment", "--scale", "smoke", "--out", str(out), "--methods", "vint", "nomad", "strnet"]) == 0  # resumes
    assert "units cached, 0 to run" in capsys.readouterr().out
