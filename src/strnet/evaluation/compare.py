"""`strnet compare A B`: are two `strnet bench` runs on the same episodes really different?

Two benchmark runs of the same tasks and episodes (by index and scene seed) are paired episode by
episode. Success is compared with the exact two-sided sign test on the discordant pairs (the episodes
that only one run reached; McNemar's exact test), SPL with a paired bootstrap over the episodes (its
mean difference, 95 % interval and two-sided p-value; `strnet.evaluation.experiment.paired_bootstrap`).
One row per task and environment, and one over all of them.

With 50 episodes per environment a difference of 6 goals out of 50 is seldom significant: the test
says how likely a difference at least as large is when the two runs are equally good.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from strnet.evaluation.experiment import paired_bootstrap

Key = tuple[str, str, int]  # (task, env, episode index)


def load_episodes(path: str | Path) -> dict[Key, dict[str, Any]]:
    """The records of a bench output folder (its episodes.jsonl) or of an episodes.jsonl file, by key."""
    path = Path(path)
    file = path / "episodes.jsonl" if path.is_dir() else path
    if not file.is_file():
        raise FileNotFoundError(f"{file}: no such file (expected a `strnet bench --out` folder or its episodes.jsonl)")
    records: dict[Key, dict[str, Any]] = {}
    for number, line in enumerate(file.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
            key = (str(record["task"]), str(record["env"]), int(record["episode"]))
            record["success"], record["spl"] = bool(record["success"]), float(record["spl"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
            raise ValueError(f"{file}, line {number}: not a bench episode record with task, env, episode, success and spl ({error})") from None
        if key in records:
            raise ValueError(f"{file}, line {number}: episode {key[2]} of {key[0]}/{key[1]} appears twice")
        records[key] = record
    if not records:
        raise ValueError(f"{file}: no episode records")
    return records


def sign_test(only_a: int, only_b: int) -> float:
    """Exact two-sided sign test of `only_a` against `only_b` discordant pairs (1.0 when there are none)."""
    from scipy.stats import binomtest

    n = only_a + only_b
    return 1.0 if n == 0 else float(binomtest(only_a, n, 0.5).pvalue)


def compare_rows(a: dict[Key, dict], b: dict[Key, dict], draws: int = 2000) -> list[dict[str, Any]]:
    """One row per (task, env) the two runs share, then an "all" row; only the shared episodes count."""
    shared = sorted(set(a) & set(b))
    if not shared:
        raise ValueError("the two runs share no episode (task, environment and episode index): nothing to compare")
    for key in shared:
        if a[key].get("seed") != b[key].get("seed"):
            raise ValueError(f"episode {key[2]} of {key[0]}/{key[1]} has scene seed {a[key].get('seed')} in one run and "
                             f"{b[key].get('seed')} in the other: not the same episodes")
    groups: dict[tuple[str, str], list[Key]] = {}
    for key in shared:
        groups.setdefault(key[:2], []).append(key)
    rows = []
    for (task, env), keys in [*groups.items(), (("all", "all"), shared)]:
        success_a = np.array([a[k]["success"] for k in keys])
        success_b = np.array([b[k]["success"] for k in keys])
        only_a, only_b = int(np.sum(success_a & ~success_b)), int(np.sum(success_b & ~success_a))
        spl = paired_bootstrap({(0, *k): a[k]["spl"] for k in keys}, {(0, *k): b[k]["spl"] for k in keys}, draws=draws)
        rows.append({"task": task, "env": env, "episodes": len(keys),
                     "success_a": float(success_a.mean()), "success_b": float(success_b.mean()),
                     "only_a": only_a, "only_b": only_b, "sign_test_p": sign_test(only_a, only_b),
                     "spl_a": float(np.mean([a[k]["spl"] for k in keys])), "spl_b": float(np.mean([b[k]["spl"] for k in keys])),
                     "spl_diff": spl["diff"], "spl_low": spl["low"], "spl_high": spl["high"], "spl_p": spl["p"]})
    return rows


def rows_markdown(rows: Sequence[dict[str, Any]], label_a: str, label_b: str) -> str:
    lines = [f"A: {label_a}", f"B: {label_b}", "",
             "| Task | Env | Episodes | SR A (%) | SR B (%) | only A | only B | sign test p | SPL A | SPL B | SPL A - B [95 %] | bootstrap p |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['env']} | {r['episodes']} | {100 * r['success_a']:.0f} | {100 * r['success_b']:.0f} | "
                     f"{r['only_a']} | {r['only_b']} | {r['sign_test_p']:.3f} | {r['spl_a']:.2f} | {r['spl_b']:.2f} | "
                     f"{r['spl_diff']:+.2f} [{r['spl_low']:+.2f}, {r['spl_high']:+.2f}] | {r['spl_p']:.3f} |")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    a, b = load_episodes(args.a), load_episodes(args.b)
    rows = compare_rows(a, b)
    left_out = len(set(a) ^ set(b))
    print(rows_markdown(rows, str(args.a), str(args.b)))
    if left_out:
        print(f"\n{left_out} episode(s) in only one of the runs are left out.")
    if args.json is not None:
        Path(args.json).write_text(json.dumps({"a": str(args.a), "b": str(args.b), "rows": rows, "unpaired": left_out}, indent=2))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("compare", help="paired comparison of two `strnet bench` runs (sign test, SPL bootstrap)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("a", help="a `strnet bench --out` folder (or its episodes.jsonl)")
    p.add_argument("b", help="another, on the same episodes")
    p.add_argument("--json", help="also write the rows to this JSON file")
    p.set_defaults(func=run)
