"""Training objectives, one per policy family, looked up by architecture name.

Diffusion policies (STRNet, NoMaD; docs/design.md, "Training recipe"):
    goal_mask ~ Bernoulli(goal_mask_prob) per sample; cond = encode(obs, goal, goal_mask)
    x0 = normalise(deltas(actions)); x_t = add_noise(x0, eps, t) with t ~ U{0..T-1}, eps ~ N(0, I)
    diffusion = mean_i(||eps_hat_i - eps_i||^2 / (L*2) * action_mask_i) / (mean(action_mask) + 1e-2)
    distance  = mean_i((d_hat_i - d_i)^2 * (1 - goal_mask_i)) / (mean(1 - goal_mask) + 1e-2)
    loss = alpha * distance + (1 - alpha) * diffusion [+ aux_action_weight * aux]
  `aux_action_weight` > 0 (off by default; strnet's, not the reference's) adds a direct regression of
  x0 from the condition by a small training-only head (`ActionProbe`, not part of the policy):
    aux = mean_i(||probe(cond_i) - x0_i||^2 / (L*2) * action_mask_i) / (mean(action_mask) + 1e-2)
  The denoiser sees the condition's effect on x0 through unit-variance noise; the probe gives the
  encoder the goal-to-action signal directly (docs/design.md, "What still fails").
  `aux_goal_weight` > 0 (off by default; strnet's) adds a regression of where the goal lies, the goal
  frame's position in the current frame (`goal_pos`, in waypoint units, divided by `goal_scale`), from
  the goal-conditioned condition, by another training-only head (`GoalProbe`):
    goal = mean_i(||goal_probe(cond_i) - goal_pos_i / goal_scale||^2 / 2 * w_i) / (mean(w) + 1e-2)
  with w_i = 0 for goal-masked samples and negatives (whose goal lies nowhere on the route), else 1.
  `distill_guidance` G != 1 (1: off, the reference; strnet's) is guidance distillation: for the
  goal-conditioned samples the noise target becomes
    base + (G - 1) (eps_T(x_t, t, c_goal) - eps_T(x_t, t, c_masked))
  with eps_T a frozen teacher's prediction for the same noisy actions and timesteps, and base the
  teacher's goal-conditioned prediction eps_T(x_t, t, c_goal) (`distill_base: teacher`: the target is
  the teacher's classifier-free guided prediction) or the drawn noise (`distill_base: noise`: the data's
  target plus the teacher's guidance direction, so the student keeps learning from the data).
  Goal-masked samples keep the drawn noise, so the student can still be guided. Sampling the student
  without guidance then approximates guidance G, at one denoiser evaluation per step instead of two.
  Deviation from the reference: its distance term scales the *batch-mean* MSE by the unmasked
  fraction, so goal-masked samples (for which the distance is meaningless) still train the distance
  head. We mask per sample, with the same reduction as the action term.

ViNT (regression, the reference `_compute_losses`):
    distance = mean_i((d_hat_i - d_i)^2)
    action   = mean_i(MSE(a_hat_i, a_i) * action_mask_i) / (mean(action_mask) + 1e-2)   (x, y, cos, sin)
    loss = alpha * 1e-2 * distance + (1 - alpha) * action       (the reference's 1e-2 scale)

Global-batch semantics: every random draw (goal mask, timesteps, noise) is made for the whole global
batch from one generator that is identical on every rank, and each rank takes its rows; the masked
means divide by the *global* mask mean (all-reduced by the trainer). With DistributedDataParallel
averaging gradients over ranks, the gradient is then the single-process gradient of the same global
batch, not an average of per-rank ratios.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Callable

import torch
import torch.nn.functional as F
from torch import nn

from strnet.models import diffusion
from strnet.registry import Registry

EPS = 1e-2  # the reference's stabiliser of the masked means

OBJECTIVES: Registry[Callable[..., "Objective"]] = Registry("training objective")


def masked_mean(values: torch.Tensor, weights: torch.Tensor, global_weight_mean: torch.Tensor) -> torch.Tensor:
    """mean(values * weights) / (global mean(weights) + 1e-2) for per-sample values (B,)."""
    return (values * weights).mean() / (global_weight_mean + EPS)


def condition_spread(cond: torch.Tensor) -> torch.Tensor:
    """How much the condition vectors (B, D) of a batch differ: the mean over dimensions of
    std / mean |value| across the batch. Near 0 means the encoder ignores its input (collapse)."""
    if cond.shape[0] < 2:
        return torch.zeros((), device=cond.device)
    cond = cond.float()
    return (cond.std(dim=0) / (cond.abs().mean(dim=0) + 1e-12)).mean()


class Objective(ABC):
    """Interface: per-sample random draws, the weights whose global means the trainer reduces, the loss."""

    def draw(self, generator: torch.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        """Random numbers for a (global) batch of `batch_size` samples, drawn on the CPU."""
        return {}

    def weights(self, batch: dict[str, torch.Tensor], draws: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Per-sample weights (B,) of the masked means, by name."""
        return {}

    @abstractmethod
    def __call__(self, policy: nn.Module, batch: dict[str, torch.Tensor], draws: dict[str, torch.Tensor],
                 weight_means: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """-> {"loss": this rank's share of the global loss, other terms (detached)}."""


class ActionProbe(nn.Module):
    """Training-only head: condition vector (B, D) -> normalised action deltas (B, L, 2)."""

    def __init__(self, cond_dim: int, len_traj_pred: int, hidden: int = 256) -> None:
        super().__init__()
        self.len_traj_pred = len_traj_pred
        self.network = nn.Sequential(nn.Linear(cond_dim, hidden), nn.SiLU(), nn.Linear(hidden, len_traj_pred * 2))

    def forward(self, cond: torch.Tensor) -> torch.Tensor:
        return self.network(cond).reshape(-1, self.len_traj_pred, 2)


class GoalProbe(nn.Module):
    """Training-only head: condition vector (B, D) -> the goal's scaled position in the robot's frame (B, 2)."""

    def __init__(self, cond_dim: int, hidden: int = 256) -> None:
        super().__init__()
        self.network = nn.Sequential(nn.Linear(cond_dim, hidden), nn.SiLU(), nn.Linear(hidden, 2))

    def forward(self, cond: torch.Tensor) -> torch.Tensor:
        return self.network(cond)


class Probes(nn.Module):
    """The training-only heads of an objective (either may be None), saved with the run state."""

    def __init__(self, action: ActionProbe | None, goal: GoalProbe | None) -> None:
        super().__init__()
        self.action = action
        self.goal = goal

    def load_state_dict(self, state_dict, strict: bool = True, assign: bool = False):
        # Run states written before the goal probe hold the action probe's tensors unprefixed.
        if state_dict and all(key.startswith("network.") for key in state_dict):
            state_dict = {f"action.{key}": value for key, value in state_dict.items()}
        return super().load_state_dict(state_dict, strict=strict, assign=assign)


def goal_probe_weight(batch: dict[str, torch.Tensor], draws: dict[str, torch.Tensor]) -> torch.Tensor:
    """1 for the samples whose goal position the goal probe learns (goal seen, not a negative), else 0."""
    return (1.0 - draws["goal_mask"]) * (~batch["goal_is_negative"]).float()


class DiffusionObjective(Objective):
    def __init__(self, alpha: float, goal_mask_prob: float, num_train_timesteps: int, len_traj_pred: int,
                 noise_draws: int = 1, aux_action_weight: float = 0.0, cond_dim: int | None = None,
                 aux_goal_weight: float = 0.0, goal_scale: float = 1.0, distill_guidance: float = 1.0,
                 distill_base: str = "teacher") -> None:
        self.alpha = alpha
        self.distill_guidance = distill_guidance
        self.distill_base = distill_base
        self.teacher: nn.Module | None = None  # set by `set_teacher` when distill_guidance != 1
        self.goal_mask_prob = goal_mask_prob
        self.num_train_timesteps = num_train_timesteps
        self.len_traj_pred = len_traj_pred
        self.noise_draws = noise_draws
        self.aux_action_weight = aux_action_weight
        self.aux_goal_weight = aux_goal_weight
        self.goal_scale = goal_scale
        self.aux = None
        if aux_action_weight > 0 or aux_goal_weight > 0:
            if cond_dim is None:
                raise ValueError("DiffusionObjective: aux_action_weight or aux_goal_weight > 0 needs the condition's size (cond_dim)")
            self.aux = Probes(ActionProbe(cond_dim, len_traj_pred) if aux_action_weight > 0 else None,
                              GoalProbe(cond_dim) if aux_goal_weight > 0 else None)

    def set_teacher(self, teacher: nn.Module) -> None:
        """The frozen policy whose guided predictions the student learns (eval mode, no gradients)."""
        self.teacher = teacher.eval().requires_grad_(False)

    def distilled_noise(self, batch: dict[str, torch.Tensor], goal_mask: torch.Tensor, noisy: torch.Tensor,
                        timesteps: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """The noise targets (N, L, 2) of guidance distillation: base + (G - 1) x the teacher's guidance
        direction for the goal-conditioned rows, the drawn noise for the goal-masked ones (rows as
        `noisy`, K per sample)."""
        obs, goal = batch["obs_image"], batch["goal_image"]
        n = obs.shape[0]
        with torch.no_grad():
            seen_or_masked = torch.cat([torch.zeros(n), torch.ones(n)]).to(obs.device)
            cond = self.teacher.encode(torch.cat([obs, obs]), torch.cat([goal, goal]), seen_or_masked)
            cond_goal, cond_masked = cond[:n], cond[n:]
            if self.noise_draws > 1:
                cond_goal = cond_goal.repeat_interleave(self.noise_draws, dim=0)
                cond_masked = cond_masked.repeat_interleave(self.noise_draws, dim=0)
            eps = self.teacher.predict_noise(torch.cat([noisy, noisy]), torch.cat([timesteps, timesteps]),
                                             torch.cat([cond_goal, cond_masked])).float()
            eps_goal, eps_masked = eps[: len(noisy)], eps[len(noisy) :]
            base = eps_goal if self.distill_base == "teacher" else noise
            guided = base + (self.distill_guidance - 1) * (eps_goal - eps_masked)
        seen = goal_mask.repeat_interleave(self.noise_draws) < 0.5
        return torch.where(seen[:, None, None], guided, noise)

    def draw(self, generator: torch.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        draws = (self.noise_draws,) if self.noise_draws > 1 else ()
        return {
            "goal_mask": (torch.rand(batch_size, generator=generator) < self.goal_mask_prob).float(),
            "timesteps": torch.randint(0, self.num_train_timesteps, (batch_size, *draws), generator=generator),
            "noise": torch.randn(batch_size, *draws, self.len_traj_pred, 2, generator=generator),
        }

    def weights(self, batch, draws):
        weights = {"action": batch["action_mask"].float(), "distance": 1.0 - draws["goal_mask"]}
        if self.aux_goal_weight > 0:
            weights["goal"] = goal_probe_weight(batch, draws)
        return weights

    def __call__(self, policy, batch, draws, weight_means):
        cond = policy.encode(batch["obs_image"], batch["goal_image"], draws["goal_mask"])
        deltas = diffusion.waypoints_to_deltas(batch["actions"][..., :2].float())
        clean = diffusion.normalize_deltas(deltas, policy.action_min, policy.action_max)
        noise, timesteps, draw_cond = draws["noise"], draws["timesteps"], cond
        if self.noise_draws > 1:  # K (timestep, noise) draws per sample share one encoder pass
            k = self.noise_draws
            clean = clean.repeat_interleave(k, dim=0)
            draw_cond = cond.repeat_interleave(k, dim=0)
            noise, timesteps = noise.flatten(0, 1), timesteps.flatten(0, 1)
        noisy = policy.noise_scheduler.add_noise(clean, noise, timesteps)
        noise_pred = policy.predict_noise(noisy, timesteps, draw_cond).float()
        target = noise
        if self.distill_guidance != 1:
            if self.teacher is None:
                raise RuntimeError(f"distill_guidance={self.distill_guidance:g} needs a teacher (DiffusionObjective.set_teacher)")
            target = self.distilled_noise(batch, draws["goal_mask"], noisy, timesteps, noise)
        per_sample = F.mse_loss(noise_pred, target, reduction="none").mean(dim=(1, 2))
        if self.noise_draws > 1:
            per_sample = per_sample.reshape(-1, self.noise_draws).mean(dim=1)
        diffusion_loss = masked_mean(per_sample, batch["action_mask"].float(), weight_means["action"])
        distance_error = (policy.predict_distance(cond).float().squeeze(-1) - batch["distance"].float()) ** 2
        distance_loss = masked_mean(distance_error, 1.0 - draws["goal_mask"], weight_means["distance"])
        loss = self.alpha * distance_loss + (1.0 - self.alpha) * diffusion_loss
        out = {"diffusion_loss": diffusion_loss.detach(), "dist_loss": distance_loss.detach(),
               "cond_spread": condition_spread(cond.detach())}
        if self.aux is not None and self.aux.action is not None:
            first = clean[:: self.noise_draws] if self.noise_draws > 1 else clean  # one copy per sample
            aux_error = F.mse_loss(self.aux.action(cond).float(), first, reduction="none").mean(dim=(1, 2))
            aux_loss = masked_mean(aux_error, batch["action_mask"].float(), weight_means["action"])
            loss = loss + self.aux_action_weight * aux_loss
            out["aux_loss"] = aux_loss.detach()
        if self.aux is not None and self.aux.goal is not None:
            target = batch["goal_pos"].float() / self.goal_scale
            goal_error = F.mse_loss(self.aux.goal(cond).float(), target, reduction="none").mean(dim=1)
            goal_loss = masked_mean(goal_error, goal_probe_weight(batch, draws), weight_means["goal"])
            loss = loss + self.aux_goal_weight * goal_loss
            out["aux_goal_loss"] = goal_loss.detach()
        return {"loss": loss, **out}


class RegressionObjective(Objective):
    def __init__(self, alpha: float) -> None:
        self.alpha = alpha

    def weights(self, batch, draws):
        return {"action": batch["action_mask"].float()}

    def __call__(self, policy, batch, draws, weight_means):
        distance_pred, action_pred = policy(batch["obs_image"], batch["goal_image"])
        distance_loss = ((distance_pred.float().squeeze(-1) - batch["distance"].float()) ** 2).mean()
        per_sample = F.mse_loss(action_pred.float(), batch["actions"].float(), reduction="none").mean(dim=(1, 2))
        action_loss = masked_mean(per_sample, batch["action_mask"].float(), weight_means["action"])
        loss = self.alpha * 1e-2 * distance_loss + (1.0 - self.alpha) * action_loss
        return {"loss": loss, "action_loss": action_loss.detach(), "dist_loss": distance_loss.detach()}


def direction_category(waypoints: torch.Tensor, angle_ranges: list[list[float]]) -> torch.Tensor:
    """waypoints (B, L, 2) -> the direction class (B,) of the last waypoint: the bin [low, high) of
    atan2(y, x) in degrees in [0, 360); an angle in no bin gets the last class (the reference's rule)."""
    end = waypoints[:, -1].double()
    angle = torch.rad2deg(torch.atan2(end[:, 1], end[:, 0]))
    angle = torch.where(angle < 0, angle + 360, angle)
    category = torch.full(angle.shape, len(angle_ranges) - 1, dtype=torch.long, device=waypoints.device)
    for i in reversed(range(len(angle_ranges))):
        low, high = angle_ranges[i]
        category = torch.where((angle >= low) & (angle < high), torch.full_like(category, i), category)
    return category


class BridgeObjective(Objective):
    """NaviBridger (docs/design.md, "NaviBridger"), the reference's loss:

        x0 = normalise(deltas(actions)); x_T = prior sample (no gradient); sigma ~ sigma sampler
        x_sigma = bridge marginal(x0, x_T, sigma, eps); D = denoiser(x_sigma, sigma, cond)
        diffusion = masked mean over samples of mean_(L,2) (1/sigma^2 + 1/sigma_data^2) (D - x0)^2
        loss = alpha * distance + (1 - alpha) * diffusion (+ states loss with the handcraft prior)
        states = NLL(log(p + 1e-8), direction class of the last waypoint) + MSE(coords, x0)

    The reference's sigma sampler ("uniform") draws the integers 0 .. 9 and uses them as sigma; sigma = 0
    gets weight 0. The distance term is masked per sample, as for NoMaD (section 11).
    """

    def __init__(self, policy_config: Any, alpha: float, goal_mask_prob: float) -> None:
        self.config = policy_config
        self.alpha = alpha
        self.goal_mask_prob = goal_mask_prob

    def draw(self, generator: torch.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        from strnet.models.navibridger import TRAIN_SIGMA_COUNT

        cfg = self.config
        if cfg.sampler_name == "uniform":
            sigma = torch.randint(0, TRAIN_SIGMA_COUNT, (batch_size,), generator=generator).float()
        elif cfg.sampler_name == "real-uniform":
            sigma = torch.rand(batch_size, generator=generator) * (cfg.sigma_max - cfg.sigma_min) + cfg.sigma_min
        else:  # lognormal, as the reference's LogNormalSampler: exp(N(-1.2, 1.2^2))
            sigma = torch.exp(-1.2 + 1.2 * torch.randn(batch_size, generator=generator))
        draws = {
            "goal_mask": (torch.rand(batch_size, generator=generator) < self.goal_mask_prob).float(),
            "sigma": sigma,
            "noise": torch.randn(batch_size, cfg.len_traj_pred, 2, generator=generator),
        }
        if cfg.prior_policy == "gaussian":
            draws["prior_noise"] = torch.randn(batch_size, cfg.len_traj_pred, 2, generator=generator)
        elif cfg.prior_policy == "cvae":
            draws["prior_latent"] = torch.randn(batch_size, cfg.latent_dim, generator=generator)
        else:  # handcraft: a seed per sample; each rank seeds its torch and numpy draws from its first row
            draws["prior_seed"] = torch.randint(0, 2**31 - 1, (batch_size,), generator=generator)
        return draws

    def weights(self, batch, draws):
        return {"action": batch["action_mask"].float(), "distance": 1.0 - draws["goal_mask"]}

    def prior_sample(self, policy, batch, draws, states) -> torch.Tensor:
        import numpy as np

        with torch.no_grad():
            if "prior_noise" in draws:
                return draws["prior_noise"]
            if "prior_latent" in draws:
                return policy.prior.module.decode(batch["obs_image"].float(), draws["prior_latent"]).float()
            seed = int(draws["prior_seed"][0])
            generator = torch.Generator().manual_seed(seed)
            x_T = policy.prior.from_states(states[0], states[1], generator, np.random.RandomState(seed))
            return x_T.to(batch["obs_image"].device)

    def __call__(self, policy, batch, draws, weight_means):
        cond = policy.encode(batch["obs_image"], batch["goal_image"], draws["goal_mask"])
        waypoints = batch["actions"][..., :2].float()
        clean = diffusion.normalize_deltas(diffusion.waypoints_to_deltas(waypoints), policy.action_min, policy.action_max)
        out: dict[str, torch.Tensor] = {}
        states_loss = None
        states = None
        if self.config.prior_policy == "handcraft":
            probs, coords = states = policy.predict_states(cond)
            category = direction_category(waypoints, self.config.angle_ranges)
            class_loss = F.nll_loss(torch.log(probs.float() + 1e-8), category)
            states_loss = class_loss + F.mse_loss(coords.float(), clean)
            out["states_loss"] = states_loss.detach()
        x_T = self.prior_sample(policy, batch, draws, states)
        terms = policy.bridge_losses(clean, draws["sigma"], x_T.float(), draws["noise"], cond)
        diffusion_loss = masked_mean(terms["mse"].float(), batch["action_mask"].float(), weight_means["action"])
        distance_error = (policy.predict_distance(cond).float().squeeze(-1) - batch["distance"].float()) ** 2
        distance_loss = masked_mean(distance_error, 1.0 - draws["goal_mask"], weight_means["distance"])
        loss = self.alpha * distance_loss + (1.0 - self.alpha) * diffusion_loss
        if states_loss is not None:
            loss = loss + states_loss
        return {"loss": loss, "diffusion_loss": diffusion_loss.detach(), "dist_loss": distance_loss.detach(),
                "denoise_mse": masked_mean(terms["xs_mse"].detach().float(), batch["action_mask"].float(), weight_means["action"]),
                "cond_spread": condition_spread(cond.detach()), **out}


class CVAEPriorObjective(Objective):
    """NaviBridger's cVAE prior on its own (`cvae.yaml`, the reference's `model_type: cvae`):

        x0 = normalise(deltas(actions)); (mean, std) = encoder([frames, x0]); z = mean + eps std
        loss = 10 MSE(decoder([frames, z]), x0) + anneal KL(N(mean, std) || N(0, I))

    with the KL summed over latents and averaged over the batch, and anneal = 1e-4 per earlier loss, capped at
    0.1 (the count lives in the model, `CVAEPriorModel.loss_calls`). Every sample trains, as in the reference
    (there is no goal, so the goal-dependent action mask does not apply).
    """

    def __init__(self, latent_dim: int) -> None:
        self.latent_dim = latent_dim

    def draw(self, generator: torch.Generator, batch_size: int) -> dict[str, torch.Tensor]:
        return {"eps": torch.randn(batch_size, self.latent_dim, generator=generator)}

    def __call__(self, policy, batch, draws, weight_means):
        waypoints = batch["actions"][..., :2].float()
        clean = diffusion.normalize_deltas(diffusion.waypoints_to_deltas(waypoints), policy.action_min, policy.action_max)
        out = policy.training_losses(batch["obs_image"], clean, draws["eps"])
        return {"loss": out["loss"], "rec_loss": out["rec_loss"].detach(), "kl_loss": out["kl_loss"].detach()}


def _diffusion(config: Any) -> DiffusionObjective:
    return DiffusionObjective(
        alpha=config.train.alpha,
        goal_mask_prob=config.goal_mask_prob,
        num_train_timesteps=config.policy.num_diffusion_iters,
        len_traj_pred=config.policy.len_traj_pred,
        noise_draws=config.train.noise_draws,
        aux_action_weight=config.train.aux_action_weight,
        cond_dim=config.policy.encoding_size,
        aux_goal_weight=config.train.aux_goal_weight,
        goal_scale=float(config.sampling.max_dist_cat),
        distill_guidance=config.train.distill_guidance,
        distill_base=config.train.distill_base,
    )


# Keyed by the objective a policy declares (`Capabilities.objective`), not by its architecture.
OBJECTIVES.register("diffusion")(_diffusion)
OBJECTIVES.register("regression")(lambda config: RegressionObjective(alpha=config.train.alpha))
OBJECTIVES.register("bridge")(lambda config: BridgeObjective(config.policy, config.train.alpha, config.goal_mask_prob))
OBJECTIVES.register("cvae_prior")(lambda config: CVAEPriorObjective(config.policy.latent_dim))


def build_objective(config: Any) -> Objective:
    """The objective a `RunConfig`'s policy declares (`config.policy.capabilities.objective`)."""
    objective = config.policy.capabilities.objective
    for key in ("aux_action_weight", "aux_goal_weight"):
        weight = getattr(config.train, key)
        if weight > 0 and objective != "diffusion":
            raise ValueError(f"{key}={weight} applies to diffusion policies (STRNet, NoMaD); "
                             f"this policy trains with the {objective!r} objective")
    if config.train.distill_guidance != 1 and (objective != "diffusion" or not config.policy.capabilities.goal_masking):
        raise ValueError(f"distill_guidance={config.train.distill_guidance:g} applies to DDPM policies that mask their goal "
                         f"(STRNet, NoMaD); this {config.arch} policy trains with the {objective!r} objective")
    return OBJECTIVES.build(objective, config)


class TrainingStep(nn.Module):
    """The policy and its objective as one module, so DistributedDataParallel sees a `forward`."""

    def __init__(self, policy: nn.Module, objective: Objective) -> None:
        super().__init__()
        self.policy = policy
        self.objective = objective
        # An objective's own trained modules (its probes), registered so that DDP syncs its gradients.
        self.aux = getattr(objective, "aux", None)

    def forward(self, batch: dict[str, torch.Tensor], draws: dict[str, torch.Tensor],
                weight_means: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return self.objective(self.policy, batch, draws, weight_means)
