"""Losses: multi-step latent rollout, DDIM-schedule action noise, decoder RAE loss (L1 + LPIPS + GAN)."""

from __future__ import annotations

import logging

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

logger = logging.getLogger(__name__)

SOBEL_X = torch.tensor([[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]]) / 8.0


def within_group(x: Tensor, group: Tensor) -> Tensor:
    """(M, ...) rows minus the mean of their group (``group`` (M,) ids): what differs between siblings.
    Differentiable; the means are summed in float64 and the result keeps ``x``'s dtype."""
    _, inv = torch.unique(group, return_inverse=True)
    flat = x.reshape(len(x), -1)
    sums = torch.zeros(int(inv.max()) + 1, flat.shape[1], dtype=torch.float64, device=x.device)
    sums = sums.index_add(0, inv, flat.double())
    mean = (sums / torch.bincount(inv).unsqueeze(1)).to(x.dtype)
    return (flat - mean[inv]).view_as(x)


def image_gradients(images: Tensor) -> tuple[Tensor, Tensor]:
    """Sobel gradients of (B, C, H, W) per channel -> (gx, gy), each (B, C, H, W)."""
    c = images.shape[1]
    kx = SOBEL_X.to(images).view(1, 1, 3, 3).repeat(c, 1, 1, 1)
    ky = kx.transpose(2, 3)
    x = F.pad(images, (1, 1, 1, 1), mode="replicate")
    return F.conv2d(x, kx, groups=c), F.conv2d(x, ky, groups=c)


def foreground_mask(target: Tensor, background: Tensor, threshold: float = 0.1) -> Tensor:
    """(B, 1, H, W) 1 where any channel of ``target`` differs from ``background`` by more than
    ``threshold`` (what moves in the episode), else 0."""
    return ((target - background).abs().amax(dim=1, keepdim=True) > threshold).to(target)


def reconstruction_loss(
    pred: Tensor, target: Tensor, gradient_weight: float = 1.0, pixel_weight: Tensor | None = None
) -> Tensor:
    """L1 on pixels + ``gradient_weight`` * L1 on Sobel gradients (edges, marks, imprint outlines).

    ``pixel_weight`` (B, 1, H, W), when given, weights both terms per pixel (a weighted mean, so the
    loss keeps its scale): with ``1 + w * foreground_mask`` the few pixels of the arm and the objects take a
    real share of the loss (w = 10 and 4 % of the frame: about a third) instead of a few percent.
    """

    def l1(a: Tensor, b: Tensor) -> Tensor:
        if pixel_weight is None:
            return F.l1_loss(a, b)
        w = pixel_weight.expand_as(a)
        return ((a - b).abs() * w).sum() / w.sum().clamp_min(1e-8)

    loss = l1(pred, target)
    if gradient_weight > 0:
        pgx, pgy = image_gradients(pred)
        tgx, tgy = image_gradients(target)
        loss = loss + gradient_weight * (l1(pgx, tgx) + l1(pgy, tgy))
    return loss


class OptionalLPIPS(nn.Module):
    """LPIPS (VGG) when its backbone weights can be loaded offline; otherwise disabled with one warning."""

    def __init__(self, net: str = "vgg"):
        super().__init__()
        self.model: nn.Module | None = None
        self.reason = ""
        try:
            import lpips

            self.model = lpips.LPIPS(net=net, verbose=False).eval()
            for p in self.model.parameters():
                p.requires_grad_(False)
        except Exception as exc:  # no weights offline, package missing, ...
            self.reason = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''}"
            logger.warning("LPIPS unavailable (%s); continuing without the LPIPS term / metric", self.reason)

    @property
    def available(self) -> bool:
        return self.model is not None

    def forward(self, pred: Tensor, target: Tensor) -> Tensor:
        """(B, 3, H, W) in [0, 1] -> per-image distance (B,), zeros when unavailable."""
        if self.model is None:
            return pred.new_zeros(pred.shape[0])
        return self.model(pred * 2 - 1, target * 2 - 1).flatten()


def hinge_d_loss(logits_real: Tensor, logits_fake: Tensor) -> Tensor:
    return 0.5 * (F.relu(1.0 - logits_real).mean() + F.relu(1.0 + logits_fake).mean())


def adaptive_gan_weight(
    rec_loss: Tensor, gan_loss: Tensor, last_layer: Tensor, lo: float = 0.01, hi: float = 100.0
) -> Tensor:
    """Balance gradient norms at the decoder's last layer: ||dL_rec|| / ||dL_gan||, clamped to [lo, hi]."""
    rec_grad = torch.autograd.grad(rec_loss, last_layer, retain_graph=True)[0]
    gan_grad = torch.autograd.grad(gan_loss, last_layer, retain_graph=True)[0]
    weight = rec_grad.norm() / (gan_grad.norm() + 1e-4)
    return weight.clamp(lo, hi).detach()


class ActionNoiser:
    """DDIM-schedule noise on normalised action blocks for robustness to guidance (DynaGuide-style).

    Per sample: timestep t ~ Geometric(p) (clamped to the schedule), noised block
    ``sqrt(alpha_prod_t) * a + sqrt(1 - alpha_prod_t) * eps``, used instead of the clean block with
    probability ``mask_prob`` (ramped linearly to ``max_mask_prob`` over training by the trainer).
    """

    def __init__(
        self, num_train_timesteps: int = 100, beta_schedule: str = "squaredcos_cap_v2", p: float = 0.05
    ):
        from diffusers import DDIMScheduler

        scheduler = DDIMScheduler(num_train_timesteps=num_train_timesteps, beta_schedule=beta_schedule)
        self.alphas_cumprod = scheduler.alphas_cumprod.float()  # (T,)
        self.p = p

    def __call__(self, actions: Tensor, mask_prob: float, generator: torch.Generator) -> Tensor:
        """actions (B, ..., F*A) normalised -> same shape, some samples replaced by their noised version."""
        if mask_prob <= 0:
            return actions
        b = actions.shape[0]
        u = torch.rand(b, generator=generator).clamp_min(1e-12)
        t = torch.floor(
            torch.log(u) / torch.log(torch.tensor(1.0 - self.p))
        ).long()  # Geometric(p) on {0,1,..}
        t = t.clamp(max=len(self.alphas_cumprod) - 1)
        alpha_prod_t = self.alphas_cumprod[t].to(actions).view(b, *([1] * (actions.dim() - 1)))
        eps = torch.randn(actions.shape, generator=generator).to(actions)
        noised = alpha_prod_t.sqrt() * actions + (1 - alpha_prod_t).sqrt() * eps
        use = (torch.rand(b, generator=generator) < mask_prob).to(actions).view_as(alpha_prod_t)
        return use * noised + (1 - use) * actions
