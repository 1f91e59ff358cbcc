"""`strnet models` prints every registered policy with the reference parameter counts."""

from __future__ import annotations

import json

import pytest

from strnet.cli import main


def test_models_table_counts(capsys):
    assert main(["models", "--repeats", "0", "--json"]) == 0
    rows = {r["policy"]: r for r in json.loads(capsys.readouterr().out)}
    # docs/design.md, "Models": the reference builds, and the same minus the unused _fc / sa_layer tensors.
    assert rows["strnet"]["reference"] == 15_693_941
    assert rows["strnet"]["encoder"] + 2 * (1000 * 1280 + 1000) == 11_826_898
    assert rows["strnet"]["action_head"] == 3_849_538 and rows["strnet"]["distance_head"] == 17_505
    assert rows["nomad"]["reference"] == 19_049_675
    assert rows["vint"]["reference"] == 29_662_397
    assert {"nomad, no history", "strnet, neither module"} <= set(rows)


@pytest.mark.slow
def test_models_table_prints_timing(capsys):
    assert main(["models", "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    assert "| strnet | 9,264,898 | 3,849,538 | 17,505 | 13,131,941 | 15,693,941 |" in out
    assert "control step (ms)" in out


@pytest.mark.slow
def test_models_selftest_checks_every_shipped_fixture(capsys):
    assert main(["models", "--selftest"]) == 0
    out = capsys.readouterr().out
    for name in ("strnet_default", "strnet_trace", "nomad_default", "nomad_trace", "vint_default",
                 "navibridger_gaussian_default", "navibridger_handcraft_default", "navibridger_cvae_default"):
        assert f"{name}: ok" in out
    assert "All outputs match." in out


def test_models_selftest_fails_on_a_difference(capsys, monkeypatch):
    from strnet.models import golden

    bad = {"strnet_default": [golden.Comparison("output.vision_encoder", max_abs=0.3, share=2500.0)]}
    monkeypatch.setattr(golden, "selftest", lambda: bad)
    assert main(["models", "--selftest"]) == 1
    out = capsys.readouterr().out
    assert "strnet_default: FAIL" in out and "output.vision_encoder: max |ours - reference| 0.3, 2500.0 times the tolerance" in out
