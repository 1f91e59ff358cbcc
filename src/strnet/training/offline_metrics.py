"""Offline metrics of a policy on GNM test splits (the reference's evaluation, dataset-level): what the
trainer's validation logs and `strnet eval` reports, so it lives in training, below both.

For the diffusion policies (STRNet, NoMaD), per test sample:

* `noise_loss_goal`, `noise_loss_nogoal`, `noise_loss_random`: the training noise-prediction MSE with
  the goal kept (mask none), masked (all) and masked with probability `goal_mask_prob` (random); the
  same noise and timesteps for the three, averaged over samples with action mask 1;
* `dist_mse`: squared error of the predicted temporal distance with the goal kept, over all samples;
* `gc_action_mse`, `uc_action_mse`: squared error of DDPM-sampled waypoints (goal-conditioned /
  goal-masked) against the label waypoints (x, y), averaged over samples, `num_samples` draws per
  observation and waypoints, over samples with action mask 1;
* `gc_waypoint_cos`, `uc_waypoint_cos`: cosine similarity of each predicted and label waypoint vector
  (averaged over waypoints), and `gc_trajectory_cos`, `uc_trajectory_cos` of the flattened trajectories.
* `gc_endpoint_r2`, `uc_endpoint_r2`: the share of the label end points' variance that the mean of the
  sampled end points explains, 1 - E|mean end - label end|^2 / Var(label end). 0 means the policy
  predicts the same trajectory whatever it sees (cosines near 1 and a small MSE can hide that: most
  trajectories point forward); 1 means it predicts each label.
* `gc_turn_direction`, `uc_turn_direction`: over the samples whose label turns by more than
  `TURN_MIN_DEG` (the bearing of its last waypoint), the share of sampled trajectories whose waypoint
  `FOLLOWED_WAYPOINT` (the one the deployment's PD rule follows) lies on the label's side: whether the
  policy turns the right way where the route turns (0.5 for a policy that turns at random, nan when
  no label turns);
* `cond_endpoint_r2` (also for NaviBridger): the same share for a ridge regression from the
  goal-conditioned condition vector to the label end point, fitted on half of the test trajectories
  and scored on the other half, and the other way round (the penalty is chosen by the same split
  within the fitted half): how much of the action the encoder has put into the condition, whatever
  the head makes of it. It needs a few thousand action samples for a 256-dimensional condition. A
  head that draws one sample from the right conditional distribution has an expected error of twice
  that distribution's variance, so with `num_samples` 1 its `gc_endpoint_r2` is near
  2 x `cond_endpoint_r2` - 1 (for a linear relation); a `gc_endpoint_r2` far below that points at the
  head, a small `cond_endpoint_r2` at the encoder and the data.

NaviBridger (a diffusion bridge, docs/design.md "NaviBridger"): `bridge_loss_goal`, `_nogoal`, `_random`,
its weighted training loss against the clean actions (the reference's evaluation compared the denoised
output with the prior sample instead), `denoise_mse_goal` the same unweighted, with sigma drawn by the
training sigma sampler and the prior sampled as in training; `dist_mse`; and the trajectory metrics of
the real bridge sampler from the prior.

NaviBridger's cVAE prior trained on its own (`cvae.yaml`): `cvae_rec_loss` (its reconstruction term, 10 MSE
through the posterior), `cvae_kl` (KL to N(0, I)) and the trajectory metrics of its prior samples
(`prior_action_mse`, `prior_endpoint_r2`, ...) over every sample.

ViNT (no noise predictor, no goal masking): `dist_mse`, `gc_action_mse` (x, y), `gc_waypoint_cos`,
`gc_trajectory_cos`, `action_loss` (its training action loss over x, y, cos, sin) and, with
learn_angle, `gc_angle_cos`.

Every value is a mean over the samples it applies to, accumulated as sums over the whole split (the
reference averages per-batch ratios with a +1e-2 stabiliser, which depends on the batch size);
`samples` and `action_samples` give the counts. All randomness comes from one seeded generator, so a
re-run gives the same numbers.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any, Iterable, Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import nn

from strnet.models import diffusion
from strnet.models.frames import newest_frames

GOAL_MASKS = ("goal", "nogoal", "random")
# Columns of the printed table, in order; a metric an architecture does not have is shown as "-".
TABLE_METRICS = (
    "noise_loss_goal", "noise_loss_nogoal", "noise_loss_random", "bridge_loss_goal", "bridge_loss_nogoal", "bridge_loss_random",
    "denoise_mse_goal", "dist_mse", "gc_action_mse", "uc_action_mse",
    "gc_waypoint_cos", "uc_waypoint_cos", "gc_trajectory_cos", "uc_trajectory_cos", "gc_endpoint_r2", "uc_endpoint_r2",
    "gc_turn_direction", "uc_turn_direction", "cond_endpoint_r2", "action_loss", "gc_angle_cos",
    "samples",
)
# `*_turn_direction`: labels turning by more than this (degrees, bearing of the last waypoint) count, and the
# waypoint judged is the one the deployment follows (`NavigatorConfig.waypoint_index`, the reference's 2).
TURN_MIN_DEG = 10.0
FOLLOWED_WAYPOINT = 2
INTEGER_METRICS = ("samples", "loc_frames", "loc_pairs", "loc_every", "loc_radius")
# Ridge penalties (on standardised features) the condition probe chooses from, by cross-validation
# within the half it fits on.
PROBE_PENALTIES = (1.0, 10.0, 100.0, 1000.0, 10000.0)


def batch_to_device(batch: Mapping[str, Any], device: torch.device) -> dict[str, Any]:
    """Move the tensors of a collated sample dict to `device` (strings stay)."""
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


class _Sums:
    """Running weighted sums: value -> sum(v * w), and the weight sum of each metric's group."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = defaultdict(float)
        self.weights: dict[str, float] = defaultdict(float)

    def add(self, name: str, per_sample: torch.Tensor, weight: torch.Tensor) -> None:
        self.sums[name] += float((per_sample.double() * weight.double()).sum())
        self.weights[name] += float(weight.double().sum())

    def means(self) -> dict[str, float]:
        return {k: (self.sums[k] / self.weights[k] if self.weights[k] > 0 else math.nan) for k in self.sums}


class _ConditionProbe:
    """Goal-conditioned condition vectors, label end points and trajectory names of the action samples."""

    def __init__(self) -> None:
        self.features: list[torch.Tensor] = []
        self.targets: list[torch.Tensor] = []
        self.groups: list[str] = []

    def add(self, cond: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor, trajectories: Sequence[str]) -> None:
        keep = mask > 0
        self.features.append(cond[keep].double().cpu())
        self.targets.append(labels[keep][:, -1].double().cpu())
        self.groups.extend(name for name, k in zip(trajectories, keep.tolist()) if k)

    def r2(self) -> float:
        """Two-fold (by trajectory) ridge R^2 of the end point; nan with fewer than four trajectories."""
        if not self.features:
            return math.nan
        x, y = torch.cat(self.features), torch.cat(self.targets)
        folds = _trajectory_folds(self.groups)
        if folds is None:
            return math.nan
        error = torch.zeros((), dtype=torch.float64)
        for held_out in (0, 1):
            fit, score = folds != held_out, folds == held_out
            penalty = _choose_penalty(x[fit], y[fit], [g for g, f in zip(self.groups, fit.tolist()) if f])
            error = error + ((ridge_predict(x[fit], y[fit], x[score], penalty) - y[score]) ** 2).sum()
        variance = ((y - y.mean(dim=0)) ** 2).sum()
        return float(1.0 - error / variance) if variance > 0 else math.nan


def _trajectory_folds(groups: Sequence[str]) -> torch.Tensor | None:
    """Fold 0 or 1 of each sample, alternating over the sorted trajectory names; None with < 4 trajectories."""
    names = sorted(set(groups))
    if len(names) < 4:
        return None
    fold_of = {name: i % 2 for i, name in enumerate(names)}
    return torch.tensor([fold_of[g] for g in groups])


def _choose_penalty(x: torch.Tensor, y: torch.Tensor, groups: Sequence[str]) -> float:
    """The PROBE_PENALTIES entry with the smallest two-fold error within (x, y), split by trajectory."""
    folds = _trajectory_folds(groups)
    if folds is None:
        return PROBE_PENALTIES[len(PROBE_PENALTIES) // 2]

    def error(penalty: float) -> float:
        return sum(float(((ridge_predict(x[folds != k], y[folds != k], x[folds == k], penalty) - y[folds == k]) ** 2).sum())
                   for k in (0, 1))

    return min(PROBE_PENALTIES, key=error)


def ridge_predict(x: torch.Tensor, y: torch.Tensor, x_new: torch.Tensor, penalty: float) -> torch.Tensor:
    """Ridge regression of y (N, K) on standardised x (N, D) with an unpenalised intercept -> predictions at x_new."""
    mean = x.mean(dim=0)
    scale = x.std(dim=0).clamp(min=1e-6) if len(x) > 1 else torch.ones_like(mean)
    z, z_new = (x - mean) / scale, (x_new - mean) / scale
    y_mean = y.mean(dim=0)
    weights = torch.linalg.solve(z.T @ z + penalty * torch.eye(z.shape[1], dtype=z.dtype), z.T @ (y - y_mean))
    return z_new @ weights + y_mean


def _trajectory_metrics(sums: _Sums, prefix: str, pred: torch.Tensor, label: torch.Tensor, mask: torch.Tensor) -> None:
    """pred (B, S, L, 2) sampled waypoints, label (B, L, 2), mask (B,)."""
    label = label[:, None].expand_as(pred)
    sums.add(f"{prefix}_action_mse", ((pred - label) ** 2).mean(dim=(1, 2, 3)), mask)
    sums.add(f"{prefix}_waypoint_cos", F.cosine_similarity(pred, label, dim=-1).mean(dim=(1, 2)), mask)
    sums.add(f"{prefix}_trajectory_cos", F.cosine_similarity(pred.flatten(2), label.flatten(2), dim=-1).mean(dim=1), mask)
    end, label_end = pred[:, :, -1].mean(dim=1), label[:, 0, -1]
    sums.add(f"_{prefix}_end_error_sq", ((end - label_end) ** 2).sum(dim=-1), mask)
    sums.add(f"_{prefix}_label_end_sq", (label_end ** 2).sum(dim=-1), mask)
    for axis in range(label_end.shape[-1]):
        sums.add(f"_{prefix}_label_end_{axis}", label_end[:, axis], mask)
    turn = torch.atan2(label_end[:, 1], label_end[:, 0])
    turning = (turn.abs() > math.radians(TURN_MIN_DEG)).float()
    followed = pred[:, :, min(FOLLOWED_WAYPOINT, pred.shape[2] - 1), 1]  # its lateral offset; its side is the bearing's sign
    same_side = (torch.sign(followed) == torch.sign(turn)[:, None]).float().mean(dim=1)
    sums.add(f"{prefix}_turn_direction", same_side, mask * turning)


def _endpoint_r2(means: dict[str, float]) -> dict[str, float]:
    """The `*_endpoint_r2` metrics from the private sums of `_trajectory_metrics`; drops those sums."""
    out = {k: v for k, v in means.items() if not k.startswith("_")}
    for prefix in ("gc", "uc", "prior"):
        if f"_{prefix}_end_error_sq" not in means:
            continue
        centre_sq = sum(means[f"_{prefix}_label_end_{axis}"] ** 2 for axis in range(2))
        variance = means[f"_{prefix}_label_end_sq"] - centre_sq
        out[f"{prefix}_endpoint_r2"] = 1.0 - means[f"_{prefix}_end_error_sq"] / variance if variance > 0 else math.nan
    return out


def _conditions(policy: nn.Module, obs: torch.Tensor, goal: torch.Tensor, random_mask: torch.Tensor) -> dict[str, torch.Tensor]:
    """The condition vectors of each GOAL_MASKS entry: goal kept, masked, and masked where `random_mask` is 1."""
    b, _, h, w = obs.shape
    context = policy.config.context_size + 1
    obs_tokens = policy.encode_observations(obs.reshape(b * context, 3, h, w)).reshape(b, context, -1)
    goal_tokens = policy.encode_goals(newest_frames(obs, policy.config.goal_frames), goal)
    masks = {"goal": torch.zeros(b, device=obs.device), "nogoal": torch.ones(b, device=obs.device), "random": random_mask}
    return {name: policy.fuse(obs_tokens, goal_tokens, mask) for name, mask in masks.items()}


def _diffusion_batch(policy: nn.Module, batch: dict[str, Any], sums: _Sums, generator: torch.Generator,
                     num_samples: int, goal_mask_prob: float, probe: _ConditionProbe) -> None:
    obs, goal = batch["obs_image"], batch["goal_image"]
    b, device = obs.shape[0], obs.device
    conds = _conditions(policy, obs, goal, (torch.rand(b, generator=generator) < goal_mask_prob).float().to(device))
    action_mask = batch["action_mask"].float()
    labels = batch["actions"][..., :2].float()
    clean = diffusion.normalize_deltas(diffusion.waypoints_to_deltas(labels), policy.action_min, policy.action_max)
    noise = torch.randn(clean.shape, generator=generator).to(device)
    timesteps = torch.randint(0, policy.noise_scheduler.config.num_train_timesteps, (b,), generator=generator).to(device)
    noisy = policy.noise_scheduler.add_noise(clean, noise, timesteps)
    for name, cond in conds.items():
        pred = policy.predict_noise(noisy, timesteps, cond).float()
        sums.add(f"noise_loss_{name}", ((pred - noise) ** 2).mean(dim=(1, 2)), action_mask)
    distance = policy.predict_distance(conds["goal"]).float().squeeze(-1)
    sums.add("dist_mse", (distance - batch["distance"].float()) ** 2, torch.ones(b, device=device))
    probe.add(conds["goal"], labels, action_mask, batch["trajectory"])
    _trajectory_metrics(sums, "gc", policy.sample_from_cond(conds["goal"], num_samples, generator).float(), labels, action_mask)
    _trajectory_metrics(sums, "uc", policy.sample_from_cond(conds["nogoal"], num_samples, generator).float(), labels, action_mask)


def _bridge_batch(policy: nn.Module, batch: dict[str, Any], sums: _Sums, generator: torch.Generator,
                  num_samples: int, goal_mask_prob: float, probe: _ConditionProbe) -> None:
    from strnet.training.objectives import BridgeObjective

    obs, goal = batch["obs_image"], batch["goal_image"]
    b, device = obs.shape[0], obs.device
    draws = {k: v.to(device) for k, v in BridgeObjective(policy.config, 0.0, goal_mask_prob).draw(generator, b).items()}
    conds = _conditions(policy, obs, goal, draws["goal_mask"])
    action_mask = batch["action_mask"].float()
    labels = batch["actions"][..., :2].float()
    clean = diffusion.normalize_deltas(diffusion.waypoints_to_deltas(labels), policy.action_min, policy.action_max)
    frames = obs if policy.prior.needs_observations else None
    x_T = policy.sample_prior(conds["goal"], frames, generator).float()  # one prior sample, shared by the three masks
    for name, cond in conds.items():
        terms = policy.bridge_losses(clean, draws["sigma"], x_T, draws["noise"], cond)
        sums.add(f"bridge_loss_{name}", terms["mse"].float(), action_mask)
        if name == "goal":
            sums.add("denoise_mse_goal", terms["xs_mse"].float(), action_mask)
    distance = policy.predict_distance(conds["goal"]).float().squeeze(-1)
    sums.add("dist_mse", (distance - batch["distance"].float()) ** 2, torch.ones(b, device=device))
    probe.add(conds["goal"], labels, action_mask, batch["trajectory"])
    for prefix, name in (("gc", "goal"), ("uc", "nogoal")):
        pred = policy.sample_from_cond(conds[name], num_samples, generator, obs_img=frames).float()
        _trajectory_metrics(sums, prefix, pred, labels, action_mask)


def _prior_network_batch(policy: nn.Module, batch: dict[str, Any], sums: _Sums, generator: torch.Generator, num_samples: int) -> None:
    """NaviBridger's cVAE prior on its own: its loss terms and the prior trajectories against the labels, every sample."""
    labels = batch["actions"][..., :2].float()
    clean = diffusion.normalize_deltas(diffusion.waypoints_to_deltas(labels), policy.action_min, policy.action_max)
    terms = policy.evaluation_terms(batch["obs_image"], clean, generator, num_samples)
    every = torch.ones(labels.shape[0], device=labels.device)
    sums.add("cvae_rec_loss", terms["cvae_rec_loss"], every)
    sums.add("cvae_kl", terms["cvae_kl"], every)
    _trajectory_metrics(sums, "prior", terms["prior_waypoints"], labels, every)


def _regression_batch(policy: nn.Module, batch: dict[str, Any], sums: _Sums) -> None:
    distance, actions = policy(batch["obs_image"], batch["goal_image"])
    labels = batch["actions"].float()
    action_mask = batch["action_mask"].float()
    b = labels.shape[0]
    sums.add("dist_mse", (distance.float().squeeze(-1) - batch["distance"].float()) ** 2, torch.ones(b, device=labels.device))
    sums.add("action_loss", ((actions.float() - labels) ** 2).mean(dim=(1, 2)), action_mask)
    _trajectory_metrics(sums, "gc", actions[:, None, :, :2].float(), labels[..., :2], action_mask)
    if labels.shape[-1] == 4:
        sums.add("gc_angle_cos", F.cosine_similarity(actions[..., 2:].float(), labels[..., 2:], dim=-1).mean(dim=1), action_mask)


@torch.no_grad()
def evaluate(
    policy: nn.Module,
    batches: Iterable[Mapping[str, Any]],
    num_samples: int = 1,
    seed: int = 0,
    goal_mask_prob: float = 0.5,
    max_batches: int | None = None,
) -> dict[str, float]:
    """Metrics of `policy` (put in eval mode) over `batches` (collated GNM sample dicts).

    Tensors are moved to the policy's device. Returns {metric: mean, "samples": n, "action_samples": n}.
    """
    was_training = policy.training
    policy.eval()
    device = next(policy.parameters()).device
    generator = torch.Generator().manual_seed(int(seed))
    sums = _Sums()
    probe = _ConditionProbe()
    samples = action_samples = 0
    sampler = policy.capabilities.sampler  # what the policy declares: ddpm, bridge or regression
    try:
        for i, batch in enumerate(batches):
            if max_batches is not None and i >= max_batches:
                break
            batch = batch_to_device(batch, device)
            if not policy.config.navigation:
                _prior_network_batch(policy, batch, sums, generator, num_samples)
            elif sampler == "bridge":
                _bridge_batch(policy, batch, sums, generator, num_samples, goal_mask_prob, probe)
            elif sampler == "ddpm":
                _diffusion_batch(policy, batch, sums, generator, num_samples, goal_mask_prob, probe)
            else:
                _regression_batch(policy, batch, sums)
            samples += int(batch["action_mask"].shape[0])
            action_samples += int(batch["action_mask"].sum())
    finally:
        policy.train(was_training)
    if samples == 0:
        raise ValueError("evaluate: the data yielded no batches")
    probe_metrics = {"cond_endpoint_r2": probe.r2()} if probe.features else {}
    return {**_endpoint_r2(sums.means()), **probe_metrics, "samples": float(samples), "action_samples": float(action_samples)}


def format_table(results: Mapping[str, Mapping[str, float]], metrics: Sequence[str] = TABLE_METRICS) -> str:
    """{row name: metrics} -> a fixed-width text table with one row per dataset/checkpoint.

    Columns are the `metrics` that some row has; counts (`samples`, `loc_frames`, ...) print as integers."""
    columns = [m for m in metrics if any(m in r for r in results.values())]
    width = max([len(n) for n in results] + [7])
    header = f"{'':<{width}}  " + "  ".join(f"{c:>17}" for c in columns)
    lines = [header]
    for name, metrics in results.items():
        cells = []
        for c in columns:
            value = metrics.get(c)
            cells.append(f"{'-':>17}" if value is None else (f"{int(value):>17d}" if c in INTEGER_METRICS else f"{value:>17.5g}"))
        lines.append(f"{name:<{width}}  " + "  ".join(cells))
    return "\n".join(lines)
