"""`strnet models`: the model zoo with parameter counts and the time of one control step."""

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
            policy.sample_from_cond(cond, num_samples, generator)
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
    header = "| policy | encoder | action head (UNet / MLP) | distance head | total | reference file | control step (ms) |"
    lines = [header, "|" + "---|" * 7]
    for r in rows:
        step = f"{r['step_ms']:.1f}" if r["step_ms"] is not None else "-"
        lines.append(
            f"| {r['policy']} | {r['encoder']:,} | {r['action_head']:,} | {r['distance_head']:,} | "
            f"{r['total']:,} | {r['reference']:,} | {step} |"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(args.threads) if args.threads else None
    rows = models_table(repeats=args.repeats)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(format_table(rows))
    print(
        f"\nParameters are trainable weights; 'reference file' adds the tensors the official checkpoints carry "
        f"but never use (EfficientNet _fc, NoMaD/ViNT sa_layer). STRNet's goal null token (our goal-masking "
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
    parser.set_defaults(func=run)
