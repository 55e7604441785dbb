"""Batched candidate sampling from a frozen LeRobot diffusion policy, and candidate selection."""

from __future__ import annotations

import torch
from diffusers import DDIMScheduler
from torch import Tensor

from lerobot_vital.steering.editing import make_edit_scheduler

OBS_IMAGES = "observation.images"
OBS_STATE = "observation.state"


class DiffusionSampler:
    """Thin access to a ``DiffusionPolicy``'s conditioning, sampler and UNet (weights never change).

    Observation histories are dicts of normalised tensors ``key -> (B, n_obs_steps, ...)`` holding the
    policy's image keys and ``observation.state``.

    ``eta`` is the stochasticity of the DDIM updates (Song et al., 2021): 0 samples with the policy's own
    ``conditional_sample`` (LeRobot's deterministic DDIM, the samples differing by their initial noise
    only); eta > 0 adds fresh noise at every update, drawn from the caller's generator (1 is DDPM-like
    ancestral sampling on the same timesteps), so samples from one initial noise differ too.
    """

    def __init__(self, policy, eta: float = 0.0) -> None:
        if eta < 0:
            raise ValueError(f"eta must be >= 0, got {eta}")
        self.policy = policy
        self.model = policy.diffusion  # DiffusionModel
        cfg = policy.config
        self.image_keys: list[str] = list(cfg.image_features)
        self.n_obs_steps: int = cfg.n_obs_steps
        self.horizon: int = cfg.horizon
        self.n_action_steps: int = cfg.n_action_steps
        self.action_dim: int = cfg.action_feature.shape[0]
        self.num_inference_steps: int = self.model.num_inference_steps
        #: first executed index inside a sampled horizon (LeRobot's convention)
        self.start: int = cfg.n_obs_steps - 1
        self.eta = float(eta)
        self._ddim: DDIMScheduler | None = None
        if self.eta > 0:
            self._ddim = make_edit_scheduler(
                dict(self.model.noise_scheduler.config), self.num_inference_steps
            )

    @property
    def input_keys(self) -> list[str]:
        return [*self.image_keys, OBS_STATE]

    def global_cond(self, history: dict[str, Tensor]) -> Tensor:
        """history: key -> (B, n_obs_steps, ...) normalised -> global conditioning (B, G)."""
        batch = {OBS_STATE: history[OBS_STATE]}
        if self.image_keys:
            batch[OBS_IMAGES] = torch.stack([history[k] for k in self.image_keys], dim=-4)
        return self.model._prepare_global_conditioning(batch)

    def sample(self, global_cond: Tensor, noise: Tensor, generator: torch.Generator | None = None) -> Tensor:
        """One batched call of the base sampler. global_cond (M, G), noise (M, T, A) -> (M, T, A).
        ``generator`` draws the per-update noise where ``eta`` > 0 (unused otherwise)."""
        if self._ddim is None:
            return self.model.conditional_sample(noise.shape[0], global_cond=global_cond, noise=noise)
        scheduler, sample = self._ddim, noise
        for t in scheduler.timesteps:
            eps = self.unet(
                sample, torch.full(sample.shape[:1], t, dtype=torch.long, device=sample.device), global_cond
            )
            fresh = self.randn(sample.shape[0], generator, sample.device, sample.dtype)
            sample = scheduler.step(eps, t, sample, eta=self.eta, variance_noise=fresh).prev_sample
        return sample

    def unet(self, sample: Tensor, timestep: Tensor, global_cond: Tensor) -> Tensor:
        return self.model.unet(sample, timestep, global_cond=global_cond)

    def executed(self, actions: Tensor) -> Tensor:
        """(M, T, A) sampled horizon -> (M, n_action_steps, A) actions that would be executed."""
        return actions[:, self.start : self.start + self.n_action_steps]

    def randn(self, batch: int, generator: torch.Generator | None, device, dtype) -> Tensor:
        noise = torch.randn(
            (batch, self.horizon, self.action_dim),
            generator=generator,
            dtype=dtype,
            device=generator.device if generator is not None else device,
        )
        return noise.to(device)


def normalize_across_candidates(scores: Tensor, eps: float = 1e-8) -> Tensor:
    """Min-max normalise each row of (B, N) scores to [0, 1]; a constant row maps to 0."""
    lo = scores.min(dim=1, keepdim=True).values
    hi = scores.max(dim=1, keepdim=True).values
    return (scores - lo) / (hi - lo).clamp_min(eps)


def select_best(scores: Tensor) -> Tensor:
    """(B, N) -> (B,) index of the best candidate per row (first one on ties)."""
    return scores.argmax(dim=1)


def gather_candidates(candidates: Tensor, index: Tensor, num_candidates: int) -> Tensor:
    """candidates (B * N, ...) grouped by row, index (B,) -> (B, ...) the chosen ones."""
    batch = index.shape[0]
    grouped = candidates.view(batch, num_candidates, *candidates.shape[1:])
    return grouped[torch.arange(batch, device=index.device), index]
