"""The onnxruntime backend of the Navigator: the exported graphs, DDPM sampling in NumPy, no PyTorch.

Same methods as TorchBackend (backend.py). The sampler reproduces the reference DDPM step
(diffusers' DDPMScheduler with fixed-small variance and x0 clipped to [-1, 1], docs/design.md, "Diffusion")
from the schedule stored in `strnet_onnx.yaml`; its noise comes from a `numpy.random.Generator`, or
from any callable `noise(shape) -> array`, which lets a test feed PyTorch's noise and compare.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from strnet.config import CONFIGS
from strnet.deploy.onnx_export import METADATA_FILE, bias_inputs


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
        self.image_size = tuple(int(v) for v in config["image_size"])
        self.len_traj_pred = int(config["len_traj_pred"])
        # Old exports carry no capabilities: the architecture's declared ones (strnet.config, no torch).
        self.capabilities = CONFIGS[self.arch].capabilities
        self.can_mask_goal = self.capabilities.goal_masking
        self.ddpm = self.capabilities.sampler == "ddpm"
        if self.ddpm:
            self.alphas_cumprod = np.asarray(self.metadata["alphas_cumprod"], dtype=np.float32)
            self.timesteps = [int(t) for t in self.metadata["timesteps"]]
            self.action_min = np.asarray(self.metadata["action_min"], dtype=np.float32)
            self.action_max = np.asarray(self.metadata["action_max"], dtype=np.float32)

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
        return self.fuse(tokens, self.encode_goals(obs_img[:, -3:], goal_img), goal_mask)

    def predict_distance(self, cond: np.ndarray) -> np.ndarray:
        return self.run("distance_head", cond=cond.astype(np.float32))[:, 0]

    def make_generator(self, seed: int | None) -> np.random.Generator:
        return np.random.default_rng(seed)

    def sample(self, cond: np.ndarray, num_samples: int, generator: Any = None) -> np.ndarray:
        """cond (1, D') -> waypoints (num_samples, L, 2) in normalised units.

        With the FiLM graphs of the export (`film_biases`, `noise_predictor_biased`), the biases are
        computed once for all steps, as strnet's PyTorch sampler does; folders exported without them
        sample the reference way.
        """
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

    def sample_reference(self, cond: np.ndarray, num_samples: int, generator: Any = None) -> np.ndarray:
        """`sample` computed as the reference does: the condition repeated per trajectory at every step."""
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
        deltas = (x + 1) / 2 * (self.action_max - self.action_min) + self.action_min
        return np.cumsum(deltas, axis=-2)


def _noise_source(generator: Any) -> Callable[[tuple[int, ...]], np.ndarray]:
    if callable(generator) and not isinstance(generator, np.random.Generator):
        return lambda shape: np.asarray(generator(shape), dtype=np.float32)
    rng = generator if isinstance(generator, np.random.Generator) else np.random.default_rng()
    return lambda shape: rng.standard_normal(shape).astype(np.float32)
