"""`strnet models`: the model zoo with parameter counts and the time of one control step.

`strnet models --selftest` instead checks every registered policy against the golden fixtures shipped
with the package (`strnet.models.golden`): this installation computes what the reference code computes.
"""

from __future__ import annotations

import argparse
import json
import time

# (label, arch, config overrides): every registered policy plus the paper's variants.
VARIANTS = [
    ("strnet", "strnet", {}),
    ("strnet, no spatial aggregation", "strnet", {"spatial_aggregation": False}),
    ("strnet, no temporal fusion", "strnet", {"temporal_fusion": False}),
    ("strnet, neither module", "strnet", {"spatial_aggregation": False, "temporal_fusion": False}),
    ("nomad", "nomad", {}),
    ("nomad, no history", "nomad", {"context_size": 0}),
    ("vint", "vint", {}),
    ("navibridger", "navibridger", {}),
    ("navibridger, handcraft prior", "navibridger", {"prior_policy": "handcraft"}),
    ("navibridger, cvae prior", "navibridger", {"prior_policy": "cvae"}),
]


def parameter_counts(policy) -> dict[str, int]:
    """Trainable parameters per part; `reference` adds the unused keys the official files carry."""
    from strnet.models.official import EXTENSION_KEYS, UNUSED_KEY, official_state_dict

    def count(module) -> int:
        return sum(p.numel() for p in module.parameters())

    names = dict(policy.named_parameters())
    extension = sum(names[k].numel() for k in EXTENSION_KEYS if k in names)
    if policy.arch == "vint":
        heads = count(policy.dist_predictor) + count(policy.action_predictor)
        parts = {"encoder": count(policy) - heads, "action_head": count(policy.action_predictor), "distance_head": count(policy.dist_predictor)}
    else:
        parts = {
            "encoder": count(policy.vision_encoder) - extension,
            "action_head": count(policy.noise_pred_net),
            "distance_head": count(policy.dist_pred_net),
        }
    parts["extension"] = extension
    # NaviBridger: the states head (in the policy file) and a prior network of its own (a second file).
    parts["states_head"] = count(policy.states_pred_net) if hasattr(policy, "states_pred_net") else 0
    prior = getattr(getattr(policy, "prior", None), "module", None)
    parts["prior_network"] = count(prior) if prior is not None else 0
    parts["total"] = count(policy) - extension
    buffers = {k for k, _ in policy.named_buffers()}
    unused = sum(v.numel() for k, v in official_state_dict(policy).items() if UNUSED_KEY.search(k) and k not in buffers)
    parts["reference"] = parts["total"] + unused
    return parts


def time_control_step(policy, repeats: int, num_samples: int = 8) -> float:
    """Median seconds of one control step: encode context + goal, distance, sample trajectories."""
    import torch

    cfg = policy.config
    width, height = cfg.image_size
    obs = torch.randn(1, 3 * (cfg.context_size + 1), height, width)
    goal = torch.randn(1, 3, height, width)
    generator = torch.Generator().manual_seed(0)
    times = []
    with torch.inference_mode():
        for _ in range(repeats + 1):
            start = time.perf_counter()
            cond = policy.encode(obs, goal)
            policy.predict_distance(cond)
            # A prior that samples from the frames themselves (NaviBridger's cVAE) gets them.
            frames = {"obs_img": obs} if policy.sampling_reads_frames else {}
            policy.sample_from_cond(cond, num_samples, generator, **frames)
            times.append(time.perf_counter() - start)
    return sorted(times[1:])[len(times[1:]) // 2]


def models_table(repeats: int = 5) -> list[dict]:
    import torch

    from strnet.models.policy import build_policy

    torch.manual_seed(0)
    rows = []
    for label, arch, overrides in VARIANTS:
        policy = build_policy(arch, **overrides).eval()
        row = {"policy": label, "arch": arch, **parameter_counts(policy)}
        row["step_ms"] = 1000 * time_control_step(policy, repeats) if repeats > 0 else None
        rows.append(row)
    return rows


def format_table(rows: list[dict]) -> str:
    header = ("| policy | encoder | action head (UNet / MLP) | distance head | total | reference file | control step (ms) "
              "| states head; prior network |")
    lines = [header, "|" + "---|" * 8]
    for r in rows:
        step = f"{r['step_ms']:.1f}" if r["step_ms"] is not None else "-"
        extra = f"{r['states_head']:,}; {r['prior_network']:,}" if r["states_head"] else "-"
        lines.append(
            f"| {r['policy']} | {r['encoder']:,} | {r['action_head']:,} | {r['distance_head']:,} | "
            f"{r['total']:,} | {r['reference']:,} | {step} | {extra} |"
        )
    return "\n".join(lines)


def run_selftest() -> int:
    """Print one line per compared output; exit status 1 when any exceeds the tolerance."""
    from strnet.models import golden

    failures = 0
    for name, results in golden.selftest().items():
        worst = max(results, key=lambda c: c.share)
        failures += sum(not c.ok for c in results)
        print(f"{name}: {'ok' if all(c.ok for c in results) else 'FAIL'} ({len(results)} outputs, largest share of the "
              f"tolerance {worst.share:.3f} on {worst.name})")
        for c in results:
            if not c.ok:
                print(f"  {c.name}: max |ours - reference| {c.max_abs:.3g}, {c.share:.1f} times the tolerance")
    tol = golden.TOLERANCE
    print(f"\nTolerance atol {tol['atol']:g}, rtol {tol['rtol']:g}; weights and inputs regenerated by rule {golden.RULE}; "
          f"sampling traces teacher-forced. {'All outputs match.' if not failures else f'{failures} output(s) differ.'}")
    return 1 if failures else 0


def run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(args.threads) if args.threads else None
    if args.selftest:
        return run_selftest()
    rows = models_table(repeats=args.repeats)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(format_table(rows))
    print(
        f"\nParameters are trainable weights; 'reference file' adds the tensors the official checkpoints carry "
        f"but never use (EfficientNet _fc, NoMaD/ViNT/NaviBridger sa_layer); NaviBridger's total includes its states "
        f"head, and the cVAE prior is a network and file of its own, not counted in the total. STRNet's goal null token (our goal-masking "
        f"extension, {rows[0]['extension']} parameters) is not counted. Control step: encode the context and "
        f"goal, predict the distance and sample 8 trajectories ({VARIANTS[0][1]} 96x96, ViNT 85x64), batch 1, "
        f"median of {args.repeats} on {torch.get_num_threads()} CPU thread(s)."
    )
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("models", help="list every registered policy with parameter counts and step time")
    parser.add_argument("--repeats", type=int, default=5, help="timed control steps per policy (0 skips timing)")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (default: torch's choice)")
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    parser.add_argument(
        "--selftest", action="store_true", help="check every registered policy against the shipped golden fixtures instead"
    )
    parser.set_defaults(func=run)
