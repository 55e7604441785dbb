"""Prediction metrics of App. D: RGB (MSE, MAE, PSNR, SSIM, LPIPS, FID) and tactile (flow EPE / angular
error, gradient cosine, photometric-stereo height MAE / RMSE), plus held-out latent rollout errors."""

from __future__ import annotations

import logging
import math

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor

from lerobot_vital.world_model.losses import foreground_mask, image_gradients

logger = logging.getLogger(__name__)


def mse(pred: Tensor, target: Tensor) -> Tensor:
    """(B, 3, H, W) -> (B,)"""
    return ((pred - target) ** 2).flatten(1).mean(1)


def foreground_mse(pred: Tensor, target: Tensor, background: Tensor, threshold: float = 0.1) -> Tensor:
    """(B, 3, H, W) -> (B,) MSE over the pixels where ``target`` differs from the static ``background``
    ((3, H, W) or (B, 3, H, W)) by more than ``threshold`` in any channel: the arm and the objects, which
    a whole-frame MSE dilutes with the table. NaN for a frame without such pixels."""
    fg = foreground_mask(target, background, threshold)
    err = ((pred - target) ** 2 * fg).flatten(1).sum(1)
    count = fg.flatten(1).sum(1) * target.shape[1]
    return torch.where(count > 0, err / count.clamp_min(1), torch.full_like(err, float("nan")))


def mae(pred: Tensor, target: Tensor) -> Tensor:
    return (pred - target).abs().flatten(1).mean(1)


def psnr(pred: Tensor, target: Tensor) -> Tensor:
    return 10 * torch.log10(1.0 / mse(pred, target).clamp_min(1e-10))


def ssim(pred: Tensor, target: Tensor, window: int = 11, sigma: float = 1.5) -> Tensor:
    """Gaussian-window SSIM (Wang et al. 2004) per image, averaged over channels -> (B,)."""
    c = pred.shape[1]
    x = torch.arange(window, dtype=pred.dtype, device=pred.device) - window // 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = g / g.sum()
    kernel = (g[:, None] * g[None, :]).expand(c, 1, window, window)

    def blur(t: Tensor) -> Tensor:
        return F.conv2d(t, kernel, groups=c)

    mu_x, mu_y = blur(pred), blur(target)
    sxx = blur(pred * pred) - mu_x**2
    syy = blur(target * target) - mu_y**2
    sxy = blur(pred * target) - mu_x * mu_y
    c1, c2 = 0.01**2, 0.03**2
    s = ((2 * mu_x * mu_y + c1) * (2 * sxy + c2)) / ((mu_x**2 + mu_y**2 + c1) * (sxx + syy + c2))
    return s.flatten(1).mean(1)


def _gray_uint8(img: Tensor) -> np.ndarray:
    return (img.mean(0).clamp(0, 1) * 255).round().byte().cpu().numpy()


def optical_flow(reference: Tensor, image: Tensor) -> np.ndarray:
    """Farneback flow from ``reference`` to ``image`` (3, H, W) -> (H, W, 2) in pixels."""
    import cv2

    return cv2.calcOpticalFlowFarneback(
        _gray_uint8(reference), _gray_uint8(image), None, 0.5, 3, 9, 3, 5, 1.1, 0
    )


def flow_errors(reference: Tensor, pred: Tensor, target: Tensor) -> tuple[float, float]:
    """End-point error (px) and angular error (degrees, Barron et al.) between the flows
    reference->pred and reference->target."""
    fp, ft = optical_flow(reference, pred), optical_flow(reference, target)
    epe = float(np.linalg.norm(fp - ft, axis=-1).mean())
    num = fp[..., 0] * ft[..., 0] + fp[..., 1] * ft[..., 1] + 1.0
    den = np.sqrt((fp**2).sum(-1) + 1.0) * np.sqrt((ft**2).sum(-1) + 1.0)
    ae = float(np.degrees(np.arccos(np.clip(num / den, -1.0, 1.0))).mean())
    return epe, ae


def gradient_cosine(pred: Tensor, target: Tensor) -> Tensor:
    """Cosine between the flattened Sobel gradient fields of the grayscale images -> (B,)."""
    gp = torch.cat(image_gradients(pred.mean(1, keepdim=True)), dim=1).flatten(1)
    gt = torch.cat(image_gradients(target.mean(1, keepdim=True)), dim=1).flatten(1)
    return F.cosine_similarity(gp, gt, dim=1, eps=1e-8)


def light_directions(azimuths_deg: tuple[float, float, float], elevation_deg: float) -> Tensor:
    """Unit light vectors (3, 3), one row per colour channel (R, G, B)."""
    el = math.radians(elevation_deg)
    rows = [
        [math.cos(el) * math.cos(math.radians(a)), math.cos(el) * math.sin(math.radians(a)), math.sin(el)]
        for a in azimuths_deg
    ]
    return torch.tensor(rows)


def photometric_stereo_height(
    image: Tensor,
    background: Tensor,
    azimuths_deg: tuple[float, float, float] = (90.0, 210.0, 330.0),
    elevation_deg: float = 45.0,
) -> Tensor:
    """Height map (H, W) of a GelSight-style image lit by R/G/B lights from three azimuths.

    Per pixel, the shading change against the no-contact background is modelled as
    ``I - I_bg = L (n - n_flat)`` with ``n_flat = (0, 0, 1)``; solving for n gives the surface gradients
    p = -n_x / n_z, q = -n_y / n_z, integrated to a height by Frankot-Chellappa (FFT Poisson).
    """
    lights = light_directions(azimuths_deg, elevation_deg).to(image)
    diff = (image - background).permute(1, 2, 0)  # (H, W, 3)
    flat = lights @ torch.tensor([0.0, 0.0, 1.0], device=image.device, dtype=image.dtype)  # (3,)
    normal = torch.linalg.solve(lights, (diff + flat).reshape(-1, 3).T).T.reshape(*diff.shape[:2], 3)
    nz = normal[..., 2].clamp_min(1e-3)
    p, q = -normal[..., 0] / nz, -normal[..., 1] / nz
    h, w = p.shape
    wx = torch.fft.fftfreq(w, device=image.device).view(1, w) * 2 * math.pi
    wy = torch.fft.fftfreq(h, device=image.device).view(h, 1) * 2 * math.pi
    denom = wx**2 + wy**2
    denom[0, 0] = 1.0
    z = (-1j * wx * torch.fft.fft2(p) - 1j * wy * torch.fft.fft2(q)) / denom
    z[0, 0] = 0.0
    height = torch.fft.ifft2(z).real
    return height - height.min()


class FID:
    """Fréchet Inception distance with torchvision's Inception-V3 when its weights load offline."""

    def __init__(self):
        self.model = None
        self.reason = ""
        try:
            from torchvision.models import Inception_V3_Weights, inception_v3

            model = inception_v3(weights=Inception_V3_Weights.IMAGENET1K_V1, aux_logits=True)
            model.fc = torch.nn.Identity()
            self.model = model.eval()
        except Exception as exc:
            self.reason = f"{type(exc).__name__}: {str(exc).splitlines()[0][:160] if str(exc) else ''}"
            logger.warning("FID unavailable (%s)", self.reason)
        self.real: list[Tensor] = []
        self.fake: list[Tensor] = []

    @property
    def available(self) -> bool:
        return self.model is not None

    @torch.no_grad()
    def _features(self, images: Tensor) -> Tensor:
        x = F.interpolate(images, size=(299, 299), mode="bilinear", align_corners=False)
        mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
        std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
        return self.model((x.cpu() - mean) / std)

    def update(self, pred: Tensor, target: Tensor) -> None:
        if self.available:
            self.fake.append(self._features(pred))
            self.real.append(self._features(target))

    def compute(self) -> float | None:
        if not self.available or not self.real:
            return None
        from scipy import linalg

        a, b = torch.cat(self.real).double().numpy(), torch.cat(self.fake).double().numpy()
        mu_a, mu_b = a.mean(0), b.mean(0)
        ca, cb = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
        covmean = linalg.sqrtm(ca @ cb).real
        return float(((mu_a - mu_b) ** 2).sum() + np.trace(ca + cb - 2 * covmean))
