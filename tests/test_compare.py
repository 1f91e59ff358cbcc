"""`strnet compare`: two bench runs paired by episode, the sign test and the SPL bootstrap."""

import json

import pytest

from strnet.cli import main
from strnet.evaluation.compare import compare_rows, load_episodes, sign_test


def write_run(path, outcomes, env="indoor", seeds=None):
    """An episodes.jsonl of (success, spl) outcomes, episode i with scene seed 1000 + i."""
    path.mkdir(parents=True, exist_ok=True)
    lines = [json.dumps({"task": "basic", "env": env, "episode": i, "seed": (seeds or {}).get(i, 1000 + i), "success": ok, "spl": spl})
             for i, (ok, spl) in enumerate(outcomes)]
    (path / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return path


def test_sign_test_hand_worked():
    # 6 discordant pairs all one way: P(0 or 6 of 6) = 2 / 64.
    assert sign_test(0, 6) == pytest.approx(2 / 64)
    assert sign_test(6, 0) == pytest.approx(2 / 64)
    # 3 against 9 of 12: 2 * (1 + 12 + 66 + 220) / 4096.
    assert sign_test(3, 9) == pytest.approx(2 * 299 / 4096)
    assert sign_test(0, 0) == 1.0 and sign_test(4, 4) == 1.0


def test_rows_pair_episodes_and_count_discordant_ones(tmp_path):
    a = write_run(tmp_path / "a", [(True, 0.9), (False, 0.0), (True, 0.5), (False, 0.0)])
    b = write_run(tmp_path / "b", [(True, 0.7), (True, 0.8), (False, 0.0), (True, 0.6), (True, 1.0)])  # one more episode
    rows = compare_rows(load_episodes(a), load_episodes(b), draws=500)
    indoor, total = rows
    assert (indoor["task"], indoor["env"], total["task"]) == ("basic", "indoor", "all")
    assert indoor["episodes"] == 4  # episode 4 is only in B
    assert (indoor["only_a"], indoor["only_b"]) == (1, 2)
    assert indoor["sign_test_p"] == pytest.approx(1.0)
    assert (indoor["success_a"], indoor["success_b"]) == (0.5, 0.75)
    assert indoor["spl_a"] == pytest.approx(1.4 / 4) and indoor["spl_b"] == pytest.approx(2.1 / 4)
    assert indoor["spl_diff"] == pytest.approx(-0.7 / 4)
    assert indoor["spl_low"] <= indoor["spl_diff"] <= indoor["spl_high"]


def test_errors_name_the_file_and_the_episode(tmp_path):
    a = write_run(tmp_path / "a", [(True, 1.0)] * 3)
    with pytest.raises(ValueError, match="scene seed 1001 in one run and 7"):
        compare_rows(load_episodes(a), load_episodes(write_run(tmp_path / "b", [(True, 1.0)] * 3, seeds={1: 7})))
    with pytest.raises(ValueError, match="share no episode"):
        compare_rows(load_episodes(a), load_episodes(write_run(tmp_path / "c", [(True, 1.0)], env="outdoor")))
    with pytest.raises(FileNotFoundError, match="strnet bench --out"):
        load_episodes(tmp_path / "missing")
    (tmp_path / "bad.jsonl").write_text(json.dumps({"task": "basic", "env": "indoor", "episode": 0, "success": True}) + "\n")
    with pytest.raises(ValueError, match=r"bad.jsonl, line 1: not a bench episode record"):
        load_episodes(tmp_path / "bad.jsonl")


def test_cli_compares_two_real_bench_runs(tmp_path, capsys):
    """Two `strnet bench` runs of the random agent on the same episodes: nothing differs."""
    for name in ("a", "b"):
        assert main(["bench", "--policy", "random", "--task", "basic", "--env", "outdoor", "--episodes", "2", "--image-size", "32", "32",
                     "--plots", "0", "--out", str(tmp_path / name), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "b" / "episodes.jsonl"), "--json", str(tmp_path / "c.json")]) == 0
    printed = capsys.readouterr().out
    assert "| basic | outdoor | 2 |" in printed and "| all | all | 2 |" in printed
    rows = json.loads((tmp_path / "c.json").read_text())["rows"]
    assert [(r["only_a"], r["only_b"], r["sign_test_p"], r["spl_diff"]) for r in rows] == [(0, 0, 1.0, 0.0)] * 2
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "nothing")]) == 2  # one line, exit 2
    assert "strnet bench --out" in capsys.readouterr().err
