"""Diffusion editing of an action chunk with reward guidance (ViTaL App. B.5).

The anchor is re-noised to the K-th-from-last timestep of the DDIM inference schedule (SDEdit) and the
last K steps are re-run. At each step the UNet's noise prediction (no gradient through the UNet) gives the
clean estimate ``pred_original_sample``; the gradient of a reward with respect to that estimate, scaled to
unit norm per sample, shifts the noise prediction::

    eps_guided = eps - guidance_scale * sqrt(1 - alpha_prod_t) * grad / ||grad||

and ``DDIMScheduler.step(eps_guided, t, x_t)`` forms x_{t-1} from the guided noise, i.e. it recomputes the
clean estimate from ``eps_guided``. That is the convention that raises the reward (tested); plugging the
unguided clean estimate into the DDIM update, as Algorithm 1 reads literally, moves the other way.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from diffusers import DDIMScheduler
from torch import Tensor

#: reward_fn(pred_original_sample (B, T, A), normalised) -> reward (B,); must be differentiable.
RewardFn = Callable[[Tensor], Tensor]
#: unet_fn(x_t (B, T, A), t (B,) long) -> eps (B, T, A)
UnetFn = Callable[[Tensor, Tensor], Tensor]


def make_edit_scheduler(base_scheduler_config: dict, num_inference_steps: int) -> DDIMScheduler:
    """A DDIM scheduler built from the base policy's scheduler config (DDPM-trained works too)."""
    scheduler = DDIMScheduler.from_config(base_scheduler_config)
    scheduler.set_timesteps(num_inference_steps)
    return scheduler


def unit_normalize(grad: Tensor, eps: float = 1e-8) -> Tensor:
    """Scale each sample's gradient to unit L2 norm (FGSM-style). grad: (B, ...)."""
    norm = grad.flatten(1).norm(dim=1).clamp_min(eps)
    return grad / norm.view(-1, *([1] * (grad.dim() - 1)))


def reward_gradient(reward_fn: RewardFn, pred_original_sample: Tensor) -> tuple[Tensor, Tensor]:
    """Gradient of ``reward_fn`` w.r.t. the clean estimate, computed outside inference/no-grad modes.

    Returns (grad (B, T, A), reward (B,)). Works when called from inside ``torch.inference_mode()``.
    """
    with torch.inference_mode(False), torch.enable_grad():
        x0 = pred_original_sample.detach().clone().requires_grad_(True)
        reward = reward_fn(x0)
        (grad,) = torch.autograd.grad(reward.sum(), x0)
    return grad.detach(), reward.detach()


@torch.no_grad()
def guided_denoise(
    scheduler: DDIMScheduler,
    unet_fn: UnetFn,
    sample: Tensor,
    timesteps: Tensor,
    reward_fn: RewardFn | None = None,
    guidance_scale: float = 0.0,
) -> tuple[Tensor, list[float]]:
    """Run DDIM steps over ``timesteps`` from ``sample`` (B, T, A), guided by ``reward_fn`` if given.

    Returns the final sample and the mean reward of the clean estimate at each guided step.
    """
    rewards: list[float] = []
    guided = reward_fn is not None and guidance_scale != 0.0
    for t in timesteps:
        t_batch = torch.full(sample.shape[:1], int(t), dtype=torch.long, device=sample.device)
        eps = unet_fn(sample, t_batch)
        if guided:
            alpha_prod_t = scheduler.alphas_cumprod[int(t)].to(sample.device, sample.dtype)
            beta_prod_t = 1 - alpha_prod_t
            pred_original_sample = (sample - beta_prod_t.sqrt() * eps) / alpha_prod_t.sqrt()
            grad, reward = reward_gradient(reward_fn, pred_original_sample)
            rewards.append(float(reward.mean()))
            eps = eps - guidance_scale * beta_prod_t.sqrt() * unit_normalize(grad)
        sample = scheduler.step(eps, t, sample).prev_sample
    return sample, rewards


def renoise(scheduler: DDIMScheduler, anchor: Tensor, num_edit_steps: int, noise: Tensor) -> Tensor:
    """x_K = sqrt(alpha_bar_K) anchor + sqrt(1 - alpha_bar_K) noise at the K-th-from-last DDIM timestep."""
    t_k = scheduler.timesteps[-num_edit_steps]
    return scheduler.add_noise(anchor, noise, t_k.reshape(1).to(anchor.device))


def edit_actions(
    scheduler: DDIMScheduler,
    unet_fn: UnetFn,
    anchor: Tensor,
    num_edit_steps: int,
    noise: Tensor,
    reward_fn: RewardFn | None = None,
    guidance_scale: float = 0.0,
) -> tuple[Tensor, list[float]]:
    """Re-noise ``anchor`` (B, T, A) to level K and denoise the last K DDIM steps with guidance.

    K = 0 returns the anchor unchanged; guidance_scale = 0 is plain SDEdit of the anchor.
    """
    num_steps = len(scheduler.timesteps)
    if not 0 <= num_edit_steps <= num_steps:
        raise ValueError(f"edit_steps={num_edit_steps} must be in [0, num_inference_steps={num_steps}]")
    if num_edit_steps == 0:
        return anchor, []
    x_k = renoise(scheduler, anchor, num_edit_steps, noise)
    return guided_denoise(
        scheduler, unet_fn, x_k, scheduler.timesteps[-num_edit_steps:], reward_fn, guidance_scale
    )
