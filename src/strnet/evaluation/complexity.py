"""Model complexity (the paper's Table 5): parameters, forward FLOPs per control step and latency.

Parameters: the whole policy (trainable, as `strnet models` counts them), and the encoder as the paper
counts it, i.e. as the reference builds it: with the tensors the reference modules carry but never use
in a forward pass (each EfficientNet trunk's classifier `_fc`, NoMaD's / ViNT's transformer template
`sa_layer`); STRNet's 9,264,898 + 2 x 1,281,000 = 11,826,898 is the paper's "11.83M".

FLOPs are counted with `torch.utils.flop_counter.FlopCounterMode` on forward passes at batch 1 (a
multiply-add is 2 FLOPs; only matrix products and convolutions are counted, as the counter does;
forward counts only, since its convolution-backward formula ignores `groups`):
- `encoder`: `encode(context, goal)`, one condition vector, split into the image trunks
  (`strnet.models.trunks.trunk_modules`) and the rest (adapters, graph / transformer, projection);
- `denoiser`: one evaluation of the noise / bridge network for one trajectory (none for a regression
  policy such as ViNT);
- `control_step`: what a robot computes per step for one goal: encode, predict the distance, sample
  `num_samples` trajectories (`strnet models`' control step).
Latency is `strnet.models.commands.time_control_step`, reported in `benchmarks/table5.py` as a ratio to
NoMaD measured in the same run.
"""

from __future__ import annotations

from typing import Any


def count_flops(fn) -> tuple[int, dict[str, int]]:
    """FLOPs of `fn()` -> (total, {module path: FLOPs, "Global": total})."""
    from torch.utils.flop_counter import FlopCounterMode

    mode = FlopCounterMode(display=False)
    with mode:
        fn()
    per_module = {name: sum(ops.values()) for name, ops in mode.get_flop_counts().items()}
    return int(mode.get_total_flops()), per_module


def _inputs(policy, batch: int = 1):
    import torch

    cfg = policy.config
    width, height = (int(v) for v in cfg.image_size)
    generator = torch.Generator().manual_seed(0)
    obs = torch.randn(batch, 3 * (int(cfg.context_size) + 1), height, width, generator=generator)
    goal = torch.randn(batch, 3, height, width, generator=generator)
    return obs, goal


def trunk_flops(policy, encode) -> tuple[int, int]:
    """(FLOPs of `encode()`, of which in the image trunks)."""
    import torch

    from strnet.models.trunks import trunk_modules

    trunks = {id(m) for m in trunk_modules(policy)}
    paths = {name for name, m in policy.named_modules() if id(m) in trunks}
    classes = {type(m).__name__ for m in trunk_modules(policy)}
    with torch.no_grad():
        total, per_module = count_flops(encode)
    # The counter names a module "<class of the outermost module called>.<path below it>" (just the class
    # when the trunk itself is called outermost); a trunk's count includes its sub-modules, so only the
    # trunks' own entries are summed.
    def is_trunk(name: str) -> bool:
        root, _, rel = name.partition(".")
        return (not rel and root in classes) or (bool(rel) and any(p == rel or p.endswith("." + rel) for p in paths))

    in_trunks = sum(v for name, v in per_module.items() if is_trunk(name))
    return total, in_trunks


def _parameter_counts(policy) -> dict[str, Any]:
    """`strnet models`' counts; a policy with no reference layout (a non-reference trunk such as the CPU
    presets' light trunk) has no reference file count (None)."""
    from strnet.models.commands import parameter_counts
    from strnet.models.official import EXTENSION_KEYS

    try:
        return parameter_counts(policy)
    except KeyError:
        heads = ("noise_pred_net", "dist_pred_net", "states_pred_net", "dist_predictor", "action_predictor")
        total = sum(p.numel() for name, p in policy.named_parameters() if name not in EXTENSION_KEYS)
        head = sum(p.numel() for name, p in policy.named_parameters() if name.split(".")[0] in heads)
        return {"encoder": total - head, "total": total, "reference": None}


def complexity_row(policy, num_samples: int = 8) -> dict[str, Any]:
    """Parameters and forward FLOPs of one policy (see the module docstring)."""
    import torch

    policy = policy.eval()
    params = _parameter_counts(policy)
    unused = params["reference"] - params["total"] if params["reference"] is not None else None
    obs, goal = _inputs(policy)
    with torch.no_grad():
        encoder, in_trunks = trunk_flops(policy, lambda: policy.encode(obs, goal))
        cond = policy.encode(obs, goal)
        denoiser = None
        if policy.capabilities.diffusion:  # a denoiser (DDPM or bridge); a regression policy has none
            sample = torch.zeros(1, int(policy.config.len_traj_pred), 2)
            denoiser, _ = count_flops(lambda: policy.predict_noise(sample, torch.tensor([0]), cond))
        frames = {"obs_img": obs} if getattr(policy, "sampling_reads_frames", False) else {}

        def step() -> None:
            c = policy.encode(obs, goal)
            policy.predict_distance(c)
            policy.sample_from_cond(c, num_samples, torch.Generator().manual_seed(0), **frames)

        control_step, _ = count_flops(step)
    return {
        "params_encoder": params["encoder"],
        "params_encoder_paper": params["encoder"] + unused if unused is not None else None,  # the reference modules, unused tensors included
        "params_total": params["total"],
        "params_reference_file": params["reference"],
        "flops_encoder": encoder,
        "flops_encoder_trunks": in_trunks,
        "flops_encoder_rest": encoder - in_trunks,
        "flops_denoiser": denoiser,
        "flops_control_step": control_step,
        "num_samples": num_samples,
        "image_size": list(policy.config.image_size),
        "context_size": int(policy.config.context_size),
    }


def _m(value) -> str:
    return "-" if value is None else f"{value / 1e6:,.2f}M"


def table5_markdown(rows: list[dict[str, Any]]) -> str:
    """Rows with `method`, the complexity_row fields and optionally `latency_ratio` / `latency_ms`."""
    head = ("| method | image | encoder params (paper's count) | encoder params (used) | policy params | encoder FLOPs "
            "| of which image trunks | rest of encoder (MACs) | one denoiser eval | control step FLOPs | control step latency / NoMaD |")
    lines = [head, "|" + "---|" * 11]
    for r in rows:
        ratio = r.get("latency_ratio")
        latency = "-" if ratio is None else f"{ratio:.2f} ({r['latency_ms']:.1f} ms)"
        w, h = r["image_size"]
        lines.append(
            f"| {r['method']} | {w}x{h} | {_m(r['params_encoder_paper'])} | {_m(r['params_encoder'])} | {_m(r['params_total'])} "
            f"| {_m(r['flops_encoder'])} | {_m(r['flops_encoder_trunks'])} | {_m(r['flops_encoder_rest'])} ({_m(r['flops_encoder_rest'] / 2)}) "
            f"| {_m(r['flops_denoiser'])} | {_m(r['flops_control_step'])} | {latency} |"
        )
    return "\n".join(lines)
