"""Benchmark report: per task/environment summary in the paper's layout, and trajectory plots.

The table reports, per task and environment, success rate (SR, %), collisions per episode, path
length (m, mean +- std over successful episodes) and SPL, as the paper's closed-loop tables do;
`comparison_markdown` puts several policies side by side (one row per policy). Rows carry the agent's
localisation mode ("learned", "oracle", or None for agents that do not localise on the map) and, in
oracle mode, `learned_top1` (how often the distance head would have picked the true node) and the
followed waypoints' bearing error against their labels beside the labels' own bearing (what driving
straight ahead would miss by; `strnet.evaluation.policy_agent`), and in learned mode how often the
closest node was the true one and how often it ran ahead of it, and where its missed goals stopped:
with the true node the map's last or the one before it (the arrival rule met beside the route), or
further back (arrival declared early: the distance head read the goal too soon).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

from strnet.evaluation.metrics import NEAR_MISS_FACTOR, summarize

# Per-step figures of oracle-localisation episodes, averaged over every step of a task/environment.
ORACLE_FIGURES = ("learned_top1", "label_bearing_error_deg", "label_bearing_deg")
# The same for learned-localisation episodes: the closest node against the true one, and how often the
# robot faced away from it; `closest_at_true_facing` is averaged over the steps facing the map only.
LEARNED_FIGURES = ("closest_at_true", "closest_ahead", "facing_away")
# A missed goal whose last decision's true node was at most this many nodes before the map's last one
# stopped at the goal's nodes; one further back declared arrival early.
MISSED_AT_GOAL_NODES = 1


def summary_table(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One summary row per (task, env), in first-seen order, plus speed figures."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in records:
        groups.setdefault((r["task"], r["env"]), []).append(r)
    rows = []
    for (task, env), group in groups.items():
        row = {"task": task, "env": env, **summarize(group), "localisation": group[0].get("localisation")}
        steps = sum(r["steps"] for r in group)
        for key in ORACLE_FIGURES + LEARNED_FIGURES:
            if any(key in r for r in group):
                row[key] = float(sum(r[key] * r["steps"] for r in group if key in r) / max(steps, 1))  # over all steps
        if any("closest_at_true_facing" in r for r in group):
            facing = [(r["closest_at_true_facing"], r["steps"] * (1 - r["facing_away"])) for r in group
                      if not math.isnan(r.get("closest_at_true_facing", math.nan))]
            weight = sum(w for _, w in facing)
            row["closest_at_true_facing"] = float(sum(v * w for v, w in facing) / weight) if weight > 0 else math.nan
        if any("true_nodes_short" in r for r in group):
            missed = [r["true_nodes_short"] for r in group if r.get("failure") == "missed_goal" and "true_nodes_short" in r]
            row["missed_at_goal_nodes"] = sum(1 for short in missed if short <= MISSED_AT_GOAL_NODES)
            row["missed_early"] = sum(1 for short in missed if short > MISSED_AT_GOAL_NODES)
        agent_s = sum(r["agent_time_s"] for r in group)
        sim_s = sum(r["sim_time_s"] for r in group)
        row["steps"] = steps
        row["control_steps_per_s"] = steps / max(agent_s + sim_s, 1e-9)
        row["sim_steps_per_s"] = steps / max(sim_s, 1e-9)
        rows.append(row)
    return rows


def _fmt(value: float, spec: str) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) else format(value, spec)


def _pct(fraction: float | None) -> str:
    return _fmt(None if fraction is None else 100 * fraction, ".0f")


def summary_markdown(rows: Sequence[dict[str, Any]], title: str = "") -> str:
    """The table; the near misses are the failed episodes that came within NEAR_MISS_FACTOR success radii
    of the goal (records without `closest_approach`, from older runs, leave the column out); with
    oracle localisation the last columns give the distance head's top-1 over the steps
    and the followed waypoints' bearing error against their labels, beside the labels' mean bearing; with
    learned localisation, the steps whose closest node was the true node and those whose was ahead of it,
    and the missed goals that stopped at the goal's nodes against those declared early."""
    lines = [f"### {title}", ""] if title else []
    top1 = any("learned_top1" in r for r in rows)
    bearing = any("label_bearing_error_deg" in r for r in rows)
    trace = any("closest_at_true" in r for r in rows)
    near = any("near_misses" in r for r in rows)
    missed = any("missed_early" in r for r in rows)
    lines += [
        "| Task | Env | Episodes | SR (%) | Collisions | Path length (m) | SPL | Control steps/s |"
        + (f" Near misses (failed within {NEAR_MISS_FACTOR:g} success radii) |" if near else "")
        + (" Learned top-1 (%) |" if top1 else "") + (" Bearing error / label bearing (deg) |" if bearing else "")
        + (" Closest node at true / ahead (%) | Facing away / closest at true facing the map (%) |" if trace else "")
        + (" Missed goals at the goal's nodes / early |" if missed else ""),
        "|---|---|---:|---:|---:|---:|---:|---:|" + ("---:|" if near else "") + ("---:|" if top1 else "") + ("---:|" if bearing else "")
        + ("---:|---:|" if trace else "") + ("---:|" if missed else ""),
    ]
    for r in rows:
        pl = "-" if math.isnan(r["path_length_mean"]) else f"{r['path_length_mean']:.2f} ± {r['path_length_std']:.2f}"
        lines.append(
            f"| {r['task']} | {r['env']} | {r['episodes']} | {100 * r['success_rate']:.0f} | {_fmt(r['collisions'], '.2f')} | "
            f"{pl} | {_fmt(r['spl'], '.2f')} | {_fmt(r['control_steps_per_s'], '.0f')} |"
            + (f" {r.get('near_misses', '-')} |" if near else "")
            + (f" {_fmt(100 * r['learned_top1'] if 'learned_top1' in r else None, '.0f')} |" if top1 else "")
            + (f" {_fmt(r.get('label_bearing_error_deg'), '.1f')} / {_fmt(r.get('label_bearing_deg'), '.1f')} |" if bearing else "")
            + (f" {_pct(r.get('closest_at_true'))} / {_pct(r.get('closest_ahead'))} |"
               f" {_pct(r.get('facing_away'))} / {_pct(r.get('closest_at_true_facing'))} |" if trace else "")
            + (f" {r.get('missed_at_goal_nodes', '-')} / {r.get('missed_early', '-')} |" if missed else "")
        )
    return "\n".join(lines) + "\n"


def comparison_markdown(tables: dict[str, Sequence[dict[str, Any]]]) -> str:
    """Policies as rows, (task, env) as column groups of SR / SPL / collisions."""
    columns: list[tuple[str, str]] = []
    for rows in tables.values():
        for r in rows:
            if (r["task"], r["env"]) not in columns:
                columns.append((r["task"], r["env"]))
    head = "| Policy | " + " | ".join(f"{t} {e} SR (%) / SPL / Coll." for t, e in columns) + " |"
    sep = "|---|" + "---:|" * len(columns)
    lines = [head, sep]
    for name, rows in tables.items():
        by_key = {(r["task"], r["env"]): r for r in rows}
        cells = []
        for key in columns:
            r = by_key.get(key)
            cells.append("-" if r is None else f"{100 * r['success_rate']:.0f} / {r['spl']:.2f} / {r['collisions']:.2f}")
        if any(r.get("localisation") == "oracle" for r in rows):
            name = f"{name} (oracle localisation)"
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_summary(out_dir: Path, records: Sequence[dict[str, Any]], title: str = "", localisation: str | None = None) -> list[dict[str, Any]]:
    """Write summary.json and summary.md into `out_dir`; returns the rows."""
    rows = summary_table(records)
    out_dir = Path(out_dir)
    from strnet.outputs import atomic_write_text

    atomic_write_text(out_dir / "summary.json", json.dumps({"title": title, "localisation": localisation, "rows": rows}, indent=2))
    atomic_write_text(out_dir / "summary.md", summary_markdown(rows, title))
    return rows


def plot_trajectories(path: Path, records: Sequence[dict[str, Any]], max_panels: int = 6) -> Path:
    """Top-down plots of the first `max_panels` episodes: scene, expert route (dashed), robot path,
    start (circle) and goal (star); green when the episode succeeded, red otherwise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from strnet.sim.scenes import build_scene
    from strnet.sim.topdown import draw_layout

    chosen = list(records)[:max_panels]
    if not chosen:
        raise ValueError("no episodes to plot")
    cols = min(3, len(chosen))
    rows = int(math.ceil(len(chosen) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(5.5 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.ravel()[len(chosen):]:
        ax.axis("off")
    for ax, r in zip(axes.ravel(), chosen):
        layout = build_scene(r["family"], r["seed"])
        draw_layout(ax, layout)
        route = list(zip(*r["route"]))
        traj = list(zip(*[p[:2] for p in r["trajectory"]]))
        ax.plot(route[0], route[1], "--", color="#3060c0", linewidth=1.0, zorder=2)
        ax.plot(traj[0], traj[1], color="#20a020" if r["success"] else "#d02020", linewidth=1.6, zorder=3)
        ax.plot(*r["start"][:2], "o", color="black", zorder=4)
        ax.plot(*r["goal"][:2], "*", color="gold", markersize=12, markeredgecolor="black", zorder=4)
        outcome = "success" if r["success"] else r["failure"]
        ax.set_title(f"{r['task']}/{r['env']} #{r['episode']}: {outcome}, {r['collisions']} coll.", fontsize=9)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
