"""The PyTorch inference backend of the Navigator (policies load with `strnet.loading.load_policy`).

The Navigator works on NumPy arrays and calls a backend for the five model queries of the encoder
factorisation (docs/design.md, "Public API"): `encode_observations`, `encode_goals`, `fuse`,
`predict_distance`, `sample`; plus `encode` (their composition as the reference runs it, one batched
call over stacked contexts) and `sample_reference` (the sampling as the reference runs it; `sample`
uses strnet's CachedSampler, cached_sampler.py, which computes the same trajectories faster).
`OnnxBackend` (onnx_backend.py) has the same methods without PyTorch.
"""

from __future__ import annotations

import numpy as np


class TorchBackend:
    """A policy (NavPolicy or VintPolicy) behind NumPy-in / NumPy-out calls, under no_grad."""

    name = "torch"

    def __init__(self, policy, device: str | None = None) -> None:
        import torch

        self.torch = torch
        self.policy = policy.eval()
        self.device = torch.device(device) if device is not None else next(policy.parameters()).device
        self.policy.to(self.device)
        config = policy.config
        self.arch = policy.arch
        self.context_size = int(config.context_size)
        self.goal_frames = int(config.goal_frames)
        self.image_size = tuple(int(v) for v in config.image_size)
        self.len_traj_pred = int(config.len_traj_pred)
        self.can_mask_goal = policy.capabilities.goal_masking
        self.sampler = None
        # The cached samplers (FiLM biases once per control step); a regression policy predicts its waypoints.
        if policy.capabilities.sampler == "ddpm":
            from strnet.deploy.cached_sampler import CachedSampler

            self.sampler = CachedSampler(self.policy)
        elif policy.capabilities.sampler == "bridge":
            from strnet.deploy.cached_sampler import CachedBridgeSampler

            self.sampler = CachedBridgeSampler(self.policy)
        # A prior that samples from the context frames themselves (NaviBridger's cVAE) gets them with `sample`.
        self.sampling_reads_frames = bool(policy.sampling_reads_frames)
        # Classifier-free guidance needs a DDPM denoiser and a goal-masked condition to guide it with.
        self.can_guide = policy.capabilities.sampler == "ddpm" and self.can_mask_goal

    def _in(self, array: np.ndarray):
        return self.torch.from_numpy(np.ascontiguousarray(array)).to(self.device)

    @staticmethod
    def _out(tensor) -> np.ndarray:
        return tensor.detach().cpu().numpy()

    def _mask(self, goal_mask: np.ndarray | None):
        return None if goal_mask is None else self._in(np.asarray(goal_mask, dtype=np.int64))

    def encode_observations(self, frames: np.ndarray) -> np.ndarray:
        """frames (N, 3, H, W) -> (N, D)."""
        with self.torch.no_grad():
            return self._out(self.policy.encode_observations(self._in(frames)))

    def encode_goals(self, current: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """current (B, 3*goal_frames, H, W), the newest frames oldest first; goals (B, 3, H, W) -> (B, D)."""
        with self.torch.no_grad():
            return self._out(self.policy.encode_goals(self._in(current), self._in(goals)))

    def fuse(self, obs_tokens: np.ndarray, goal_tokens: np.ndarray, goal_mask: np.ndarray | None) -> np.ndarray:
        """obs_tokens (B, c+1, D), goal_tokens (B, D), goal_mask (B,) or None -> cond (B, D')."""
        with self.torch.no_grad():
            return self._out(self.policy.fuse(self._in(obs_tokens), self._in(goal_tokens), self._mask(goal_mask)))

    def encode(self, obs_img: np.ndarray, goal_img: np.ndarray, goal_mask: np.ndarray | None) -> np.ndarray:
        """The reference computation: obs_img (B, 3(c+1), H, W), goal_img (B, 3, H, W) -> cond."""
        with self.torch.no_grad():
            return self._out(self.policy.encode(self._in(obs_img), self._in(goal_img), self._mask(goal_mask)))

    def predict_distance(self, cond: np.ndarray) -> np.ndarray:
        """cond (B, D') -> (B,)."""
        with self.torch.no_grad():
            return self._out(self.policy.predict_distance(self._in(cond)))[:, 0]

    def make_generator(self, seed: int | None):
        generator = self.torch.Generator(device="cpu")
        if seed is None:
            generator.seed()
        else:
            generator.manual_seed(int(seed))
        return generator

    def _frames(self, obs_img: np.ndarray | None) -> dict:
        """The context frames as the sampler's keyword, for a policy whose sampling reads them (else nothing)."""
        if not self.sampling_reads_frames:
            return {}
        if obs_img is None:
            raise ValueError(f"the {self.arch} policy samples from the context frames (its prior reads them): "
                             "pass obs_img (1, 3*(context_size+1), H, W) to sample")
        return {"obs_img": self._in(np.asarray(obs_img, dtype=np.float32))}

    def check_guidance(self, masked: np.ndarray | None, guidance: float) -> None:
        """Raise unless this policy can guide and the goal-masked condition to guide with is given."""
        if not self.can_guide:
            raise ValueError(f"guidance={guidance}: classifier-free guidance needs a DDPM policy that can mask its goal "
                             f"(strnet, nomad); the {self.arch} policy is not one")
        if masked is None:
            raise ValueError(f"guidance={guidance} needs the goal-masked condition (masked=...) to guide with")

    def sample(self, cond: np.ndarray, num_samples: int, generator=None, obs_img: np.ndarray | None = None,
               masked: np.ndarray | None = None, guidance: float = 1.0) -> np.ndarray:
        """cond (1, D') [, obs_img (1, 3(c+1), H, W), the context frames, oldest first] -> waypoints
        (num_samples, L, 2) in normalised units. Only a prior that samples from the frames reads obs_img.
        `guidance` other than 1 guides the denoiser with `masked` (1, D'), the goal-masked condition of
        the same context (classifier-free guidance, `strnet.models.diffusion.guided_noise`)."""
        if guidance != 1:
            self.check_guidance(masked, guidance)
            return self._out(self.sampler.sample(self._in(cond), num_samples, generator, masked=self._in(masked),
                                                 guidance=guidance))
        if self.sampler is None:  # a regression policy: one predicted trajectory
            return self.sample_reference(cond, num_samples, generator, obs_img)
        return self._out(self.sampler.sample(self._in(cond), num_samples, generator, **self._frames(obs_img)))

    def sample_reference(self, cond: np.ndarray, num_samples: int, generator=None, obs_img: np.ndarray | None = None,
                         masked: np.ndarray | None = None, guidance: float = 1.0) -> np.ndarray:
        """`sample` computed as the reference does: the condition repeated per trajectory, eager UNet calls."""
        with self.torch.no_grad():
            if guidance == 1:
                return self._out(self.policy.sample_from_cond(self._in(cond), num_samples, generator, **self._frames(obs_img)))[0]
            self.check_guidance(masked, guidance)
            from strnet.models.diffusion import guided_noise

            policy, masked_cond = self.policy, self._in(masked)

            def noise_fn(x, t, cond_rows):
                return guided_noise(policy.predict_noise(x, t, cond_rows),
                                    policy.predict_noise(x, t, masked_cond.expand(len(x), -1)), guidance)

            return self._out(policy.sample_from_cond(self._in(cond), num_samples, generator, noise_fn=noise_fn))[0]
