"""The onnxruntime backend of the Navigator: the exported graphs, DDPM and bridge sampling in NumPy, no PyTorch.

Same methods as TorchBackend (backend.py). The DDPM sampler reproduces the reference DDPM step
(diffusers' DDPMScheduler with fixed-small variance and x0 clipped to [-1, 1], docs/design.md, "Diffusion")
from the schedule stored in `strnet_onnx.yaml`. NaviBridger's sampler is the Heun bridge sampler with churn
(models/navibridger.py, `heun_bridge_sample`; docs/design.md, "NaviBridger") over the `bridge_*` graphs,
from the prior's sample: Gaussian noise, the handcraft rule on the `states_head` graph's output
(models/handcraft_prior.py, the same code as PyTorch's) or the cVAE decoder graphs on the context frames.

Random draws come from a `numpy.random.Generator`, from any callable `noise(shape) -> array` (normal draws
only: enough for DDPM and the gaussian and cvae priors), or from any object with `Draws`' three methods,
which lets a test feed PyTorch's draws and compare.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from strnet.config import CONFIGS
from strnet.deploy.onnx_export import METADATA_FILE, bias_inputs
from strnet.models.frames import newest_frames
from strnet.models.handcraft_prior import HandcraftRule


def ddpm_step(eps: np.ndarray, t: int, prev_t: int, x: np.ndarray, alphas_cumprod: np.ndarray, noise: np.ndarray | None) -> np.ndarray:
    """One reverse step x_t -> x_{t-1} (epsilon prediction, x0 clipped to [-1, 1], fixed-small variance)."""
    alpha_t = alphas_cumprod[t]
    alpha_prev = alphas_cumprod[prev_t] if prev_t >= 0 else np.float32(1.0)
    beta_t, beta_prev = 1 - alpha_t, 1 - alpha_prev
    current_alpha = alpha_t / alpha_prev
    current_beta = 1 - current_alpha
    x0 = np.clip((x - np.sqrt(beta_t) * eps) / np.sqrt(alpha_t), -1.0, 1.0)
    mean = (np.sqrt(alpha_prev) * current_beta / beta_t) * x0 + (np.sqrt(current_alpha) * beta_prev / beta_t) * x
    if t > 0 and noise is not None:
        variance = max(float(beta_prev / beta_t * current_beta), 1e-20)
        mean = mean + np.float32(np.sqrt(variance)) * noise
    return mean.astype(np.float32)


def ode_drift(x: np.ndarray, sigma: np.float32, denoised: np.ndarray, x_T: np.ndarray, sigma_max: float, guidance: float) -> np.ndarray:
    """dx/dsigma of the bridge's probability-flow ODE, -sigma [(D - x)/sigma^2 - w (x_T - x)/(T^2 - sigma^2)], in float32."""
    s2 = sigma * sigma
    toward_data = (denoised - x) / s2
    toward_end = (x_T - x) / (np.float32(sigma_max**2) - s2)
    return np.float32(-0.5) * (np.float32(2) * sigma) * (toward_data - np.float32(guidance) * toward_end)


def heun_bridge(denoiser: Callable[[np.ndarray, np.float32], np.ndarray], x_T: np.ndarray, sigmas: np.ndarray, sigma_max: float,
                churn_step_ratio: float, guidance: float, normal: Callable[[tuple[int, ...]], np.ndarray]) -> np.ndarray:
    """x_T (N, L, 2) -> x_0 in [-1, 1]: step i is a churn sub-step from sigma_i to sigma_hat_i along the SDE drift
    -2 (D - x)/sigma with one `normal(x.shape)` draw, then a Heun step to sigma_{i+1} (Euler into the final 0).
    `denoiser(x, sigma)` is the clamped denoiser; the same arithmetic as models/navibridger.py in float32."""
    x = x_T.astype(np.float32)
    ratio = np.float32(churn_step_ratio)
    for i in range(len(sigmas) - 1):
        sigma, sigma_next = sigmas[i], sigmas[i + 1]
        if churn_step_ratio > 0:
            sigma_hat = (sigma_next - sigma) * ratio + sigma
            g2 = np.float32(2) * sigma
            d_1 = -g2 * ((denoiser(x, sigma) - x) / (sigma * sigma))
            dt = sigma_hat - sigma
            x = x + d_1 * dt + normal(x.shape) * np.sqrt(np.abs(dt)) * np.sqrt(g2)
        else:
            sigma_hat = sigma
        d = ode_drift(x, sigma_hat, denoiser(x, sigma_hat), x_T, sigma_max, guidance)
        dt = sigma_next - sigma_hat
        if sigma_next == 0:
            x = x + d * dt
        else:
            x_2 = x + d * dt
            d_2 = ode_drift(x_2, sigma_next, denoiser(x_2, sigma_next), x_T, sigma_max, guidance)
            x = x + (d + d_2) / np.float32(2) * dt
    return np.clip(x, -1, 1).astype(np.float32)


def bridge_sigmas_evaluated(sigmas: np.ndarray, churn_step_ratio: float) -> np.ndarray:
    """Every sigma at which `heun_bridge` evaluates the denoiser (sigma_i, sigma_hat_i, the Heun end points), each
    once, computed as `heun_bridge` computes them (so a lookup by value finds them)."""
    values = [sigmas[:-1]]
    if churn_step_ratio > 0:
        values.append((sigmas[1:] - sigmas[:-1]) * np.float32(churn_step_ratio) + sigmas[:-1])
    values.append(sigmas[1:-1])
    return np.unique(np.concatenate(values)).astype(np.float32)


class OnnxBackend:
    """Runs the graphs of `strnet export onnx` with onnxruntime."""

    name = "onnx"

    def __init__(self, folder: str | os.PathLike, providers: list[str] | None = None, threads: int | None = None) -> None:
        import onnxruntime as ort
        import yaml

        folder = Path(folder)
        self.folder = folder
        meta_path = folder / METADATA_FILE
        if not meta_path.is_file():
            raise FileNotFoundError(f"{meta_path}: missing; export the policy with `strnet export onnx CKPT {folder}`")
        self.metadata = yaml.safe_load(meta_path.read_text())
        options = ort.SessionOptions()
        options.log_severity_level = 3  # constant-folding notices about CastLike are not problems
        if threads:
            options.intra_op_num_threads = int(threads)
        providers = providers or ["CPUExecutionProvider"]
        self.sessions = {
            name: ort.InferenceSession(str(folder / file), options, providers=providers)
            for name, file in self.metadata["graphs"].items()
        }
        config = self.metadata["config"]
        self.arch = self.metadata["arch"]
        self.context_size = int(config["context_size"])
        self.goal_frames = int(config.get("goal_frames", 1))  # exports before the key: the current frame alone
        self.image_size = tuple(int(v) for v in config["image_size"])
        self.len_traj_pred = int(config["len_traj_pred"])
        # Old exports carry no capabilities: the architecture's declared ones (strnet.config, no torch).
        self.capabilities = CONFIGS[self.arch].capabilities
        self.can_mask_goal = self.capabilities.goal_masking
        self.ddpm = self.capabilities.sampler == "ddpm"
        self.bridge = self.capabilities.sampler == "bridge"
        self.prior = self.metadata.get("prior_policy") if self.bridge else None
        # NaviBridger's cVAE prior samples from the context frames: the Navigator then passes them to `sample`.
        self.sampling_reads_frames = self.prior == "cvae"
        self.can_guide = False  # classifier-free guidance (NavigatorConfig.guidance) runs in the PyTorch backend only
        if self.ddpm or self.bridge:
            self.action_min = np.asarray(self.metadata["action_min"], dtype=np.float32)
            self.action_max = np.asarray(self.metadata["action_max"], dtype=np.float32)
        if self.ddpm:
            self.alphas_cumprod = np.asarray(self.metadata["alphas_cumprod"], dtype=np.float32)
            self.timesteps = [int(t) for t in self.metadata["timesteps"]]
        if self.bridge:
            self._check_bridge_export(meta_path, config)
            self.sigmas = np.asarray(self.metadata["sigmas"], dtype=np.float32)
            self.handcraft = HandcraftRule.from_config(config) if self.prior == "handcraft" else None

    def _check_bridge_export(self, meta_path: Path, config: dict[str, Any]) -> None:
        """A NaviBridger folder needs the sampler's settings and its prior's graphs; name what is missing."""
        keys = ("sigmas", "prior_policy", "sigma_max", "churn_step_ratio", "guidance", "clip_denoised")
        missing = [k for k in keys if k not in self.metadata]
        needed = {"gaussian": (), "handcraft": ("states_head",), "cvae": ("cvae_frames", "cvae_decoder")}.get(self.prior)
        if missing or needed is None:
            raise ValueError(f"{meta_path}: a {self.arch} export needs the bridge sampler's keys {list(keys)} with prior_policy "
                             f"one of gaussian, handcraft, cvae; missing {missing}, prior_policy {self.prior!r}: re-export it "
                             "with this strnet version")
        graphs = [g for g in ("bridge_denoiser", *needed) if g not in self.sessions]
        if graphs:
            raise ValueError(f"{meta_path}: the {self.prior} prior samples with the graphs {graphs}, which the folder lacks")

    def run(self, graph: str, **inputs: np.ndarray) -> np.ndarray:
        return self.sessions[graph].run(None, {k: np.ascontiguousarray(v) for k, v in inputs.items()})[0]

    def encode_observations(self, frames: np.ndarray) -> np.ndarray:
        return self.run("obs_trunk", frames=frames.astype(np.float32))

    def encode_goals(self, current: np.ndarray, goals: np.ndarray) -> np.ndarray:
        return self.run("goal_trunk", current=current.astype(np.float32), goal=goals.astype(np.float32))

    def fuse(self, obs_tokens: np.ndarray, goal_tokens: np.ndarray, goal_mask: np.ndarray | None) -> np.ndarray:
        inputs: dict[str, Any] = {"obs_tokens": obs_tokens.astype(np.float32), "goal_tokens": goal_tokens.astype(np.float32)}
        if self.can_mask_goal:
            mask = np.zeros(obs_tokens.shape[0], dtype=np.int64) if goal_mask is None else np.asarray(goal_mask, dtype=np.int64)
            inputs["goal_mask"] = mask
        elif goal_mask is not None and np.any(goal_mask):
            raise ValueError(f"{self.arch} cannot mask the goal (it was never trained to explore); use nomad or strnet")
        return self.run("fusion", **inputs)

    def encode(self, obs_img: np.ndarray, goal_img: np.ndarray, goal_mask: np.ndarray | None) -> np.ndarray:
        b, _, h, w = obs_img.shape
        frames = obs_img.reshape(b * (self.context_size + 1), 3, h, w)
        tokens = self.encode_observations(frames).reshape(b, self.context_size + 1, -1)
        return self.fuse(tokens, self.encode_goals(newest_frames(obs_img, self.goal_frames), goal_img), goal_mask)

    def predict_distance(self, cond: np.ndarray) -> np.ndarray:
        return self.run("distance_head", cond=cond.astype(np.float32))[:, 0]

    def make_generator(self, seed: int | None) -> np.random.Generator:
        return np.random.default_rng(seed)

    def sample(self, cond: np.ndarray, num_samples: int, generator: Any = None, obs_img: np.ndarray | None = None) -> np.ndarray:
        """cond (1, D') [, obs_img (1, 3(c+1), H, W), the context frames a cvae prior reads] -> waypoints
        (num_samples, L, 2) in normalised units.

        With the FiLM graphs of the export (`film_biases`, `noise_predictor_biased`; NaviBridger's
        `bridge_film_biases`, `bridge_denoiser_biased`), the biases are computed once for all steps, as strnet's
        PyTorch samplers do; folders exported without them sample the reference way.
        """
        if self.bridge:
            return self._sample_bridge(cond, num_samples, generator, obs_img, cached=True)
        if not self.ddpm:  # one regressed trajectory (the action_head graph), repeated per sample
            positions = self.run("action_head", cond=cond.astype(np.float32))[0, :, :2]
            return np.repeat(positions[None], num_samples, axis=0)
        if "film_biases" not in self.sessions:
            return self.sample_reference(cond, num_samples, generator)
        timesteps = np.asarray(self.timesteps, dtype=np.int64)
        conds = np.repeat(cond.astype(np.float32), len(timesteps), axis=0)
        biases = self.sessions["film_biases"].run(None, {"timestep": timesteps, "cond": conds})  # [(T, C_i)]

        def noise_fn(x: np.ndarray, i: int) -> np.ndarray:
            return self.run("noise_predictor_biased", sample=x, **bias_inputs(b[i : i + 1] for b in biases))

        return self._ddpm(noise_fn, num_samples, generator)

    def sample_reference(self, cond: np.ndarray, num_samples: int, generator: Any = None, obs_img: np.ndarray | None = None) -> np.ndarray:
        """`sample` computed as the reference does: the condition repeated per trajectory at every step."""
        if self.bridge:
            return self._sample_bridge(cond, num_samples, generator, obs_img, cached=False)
        if not self.ddpm:
            return self.sample(cond, num_samples, generator)
        conds = np.repeat(cond.astype(np.float32), num_samples, axis=0)

        def noise_fn(x: np.ndarray, i: int) -> np.ndarray:
            timestep = np.full((num_samples,), self.timesteps[i], dtype=np.int64)
            return self.run("noise_predictor", sample=x, timestep=timestep, cond=conds)

        return self._ddpm(noise_fn, num_samples, generator)

    def _ddpm(self, noise_fn: Callable[[np.ndarray, int], np.ndarray], num_samples: int, generator: Any) -> np.ndarray:
        """The reverse diffusion with `noise_fn(x, step index)`; x_T, then one noise draw per step t > 0."""
        noise = _noise_source(generator)
        shape = (num_samples, self.len_traj_pred, 2)
        x = noise(shape)
        for i, t in enumerate(self.timesteps):
            eps = noise_fn(x, i)
            prev_t = self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1
            x = ddpm_step(eps, t, prev_t, x, self.alphas_cumprod, noise(shape) if t > 0 else None)
        return self._waypoints(x)

    def _waypoints(self, x: np.ndarray) -> np.ndarray:
        deltas = (x + 1) / 2 * (self.action_max - self.action_min) + self.action_min
        return np.cumsum(deltas, axis=-2)

    # NaviBridger

    def _sample_bridge(self, cond: np.ndarray, num_samples: int, generator: Any, obs_img: np.ndarray | None, cached: bool) -> np.ndarray:
        """The prior for the one condition, then the Heun bridge sampler; the draws in PyTorch's order (the prior's,
        then one normal tensor per step). `cached`: FiLM biases of every evaluated sigma once (when exported)."""
        if cond.shape[0] != 1:
            raise ValueError(f"OnnxBackend.sample: cond must be (1, D), got {cond.shape}")
        draws = _draws(generator)
        cond = cond.astype(np.float32)
        x_T = self._bridge_prior(cond, num_samples, draws, obs_img)
        meta = self.metadata
        if cached and "bridge_film_biases" in self.sessions:
            sigmas = bridge_sigmas_evaluated(self.sigmas, meta["churn_step_ratio"])
            biases = self.sessions["bridge_film_biases"].run(None, {"sigma": sigmas, "cond": np.repeat(cond, len(sigmas), axis=0)})
            row = {float(s): i for i, s in enumerate(sigmas)}

            def network(x: np.ndarray, sigma: np.float32) -> np.ndarray:
                i = row[float(sigma)]
                return self.run("bridge_denoiser_biased", sample=x, sigma=np.full(x.shape[0], sigma, dtype=np.float32),
                                **bias_inputs(b[i : i + 1] for b in biases))
        else:
            conds = np.repeat(cond, num_samples, axis=0)

            def network(x: np.ndarray, sigma: np.float32) -> np.ndarray:
                return self.run("bridge_denoiser", sample=x, sigma=np.full(x.shape[0], sigma, dtype=np.float32), cond=conds)

        clip = bool(meta["clip_denoised"])

        def denoiser(x: np.ndarray, sigma: np.float32) -> np.ndarray:
            denoised = network(x, sigma)
            return np.clip(denoised, -1, 1) if clip else denoised

        x = heun_bridge(denoiser, x_T, self.sigmas, meta["sigma_max"], meta["churn_step_ratio"], meta["guidance"], draws.normal)
        return self._waypoints(x)

    def _bridge_prior(self, cond: np.ndarray, num_samples: int, draws: "Draws", obs_img: np.ndarray | None) -> np.ndarray:
        """x_T (num_samples, L, 2) of the folder's prior for one condition (1, D)."""
        shape = (num_samples, self.len_traj_pred, 2)
        if self.prior == "gaussian":
            return draws.normal(shape)
        if self.prior == "handcraft":
            probs, coords = self.sessions["states_head"].run(None, {"cond": cond})
            rng = draws.legacy_rng()  # drawn first, as PyTorch seeds numpy's generator before the classes
            return self.handcraft.sample(np.repeat(probs, num_samples, axis=0), np.repeat(coords, num_samples, axis=0),
                                         draws.category, rng)
        if obs_img is None:
            raise ValueError(f"the {self.arch} export samples its cvae prior from the context frames: "
                             "pass obs_img (1, 3*(context_size+1), H, W) to sample")
        latent = draws.normal((num_samples, int(self.metadata["config"]["latent_dim"])))
        features = self.run("cvae_frames", obs_img=np.asarray(obs_img, dtype=np.float32))  # once for all samples
        return self.run("cvae_decoder", frame_features=np.repeat(features, num_samples, axis=0), latent=latent)


class Draws:
    """The random draws of sampling from a `numpy.random.Generator`. Any object with these three methods can
    stand in (a test passes one that draws what PyTorch draws, in PyTorch's order)."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def normal(self, shape: tuple[int, ...]) -> np.ndarray:
        """Standard normal float32 values (DDPM and bridge noise, the gaussian prior, the cVAE latent)."""
        return self.rng.standard_normal(shape).astype(np.float32)

    def category(self, probs: np.ndarray) -> int:
        """A class drawn with probabilities `probs` (the handcraft prior's direction): argmax p / q, q ~ Exp(1),
        the exponential-race draw that torch.multinomial also uses."""
        return int(np.argmax(np.asarray(probs, dtype=np.float64) / self.rng.standard_exponential(len(probs))))

    def legacy_rng(self) -> np.random.RandomState:
        """numpy's legacy generator, seeded from this one, for the handcraft prior's normal and uniform draws."""
        return np.random.RandomState(int(self.rng.integers(0, 2**31 - 1)))


class _NormalOnly:
    """`Draws` from a callable noise(shape): normal draws only."""

    def __init__(self, noise: Callable[[tuple[int, ...]], np.ndarray]) -> None:
        self._noise = noise

    def normal(self, shape: tuple[int, ...]) -> np.ndarray:
        return np.asarray(self._noise(shape), dtype=np.float32)

    def category(self, probs: np.ndarray) -> int:
        raise self._error()

    def legacy_rng(self) -> np.random.RandomState:
        raise self._error()

    @staticmethod
    def _error() -> ValueError:
        return ValueError("the handcraft prior draws a class and uses numpy's legacy generator: pass a numpy Generator or "
                          "an object with normal, category and legacy_rng methods, not a noise(shape) callable")


def _draws(generator: Any):
    if all(hasattr(generator, m) for m in ("normal", "category", "legacy_rng")) and not isinstance(generator, np.random.Generator):
        return generator
    if callable(generator) and not isinstance(generator, np.random.Generator):
        return _NormalOnly(generator)
    return Draws(generator if isinstance(generator, np.random.Generator) else np.random.default_rng())


def _noise_source(generator: Any) -> Callable[[tuple[int, ...]], np.ndarray]:
    return _draws(generator).normal
