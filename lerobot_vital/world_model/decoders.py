"""Latent-grid image decoders (VQ-VAE style, App. B.2) and the PatchGAN discriminator for their loss."""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from lerobot_vital.world_model.configuration import DecoderConfig


class DecoderResBlock(nn.Module):
    """VQ-VAE residual block: ReLU-conv3x3(res_channels)-ReLU-conv1x1(channels), plus identity."""

    def __init__(self, channels: int, res_channels: int):
        super().__init__()
        self.block = nn.Sequential(
            nn.ReLU(),
            nn.Conv2d(channels, res_channels, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(res_channels, channels, 1),
        )

    def forward(self, x: Tensor) -> Tensor:
        return x + self.block(x)


def _upsample(in_ch: int, out_ch: int, factor: int) -> nn.Module:
    """Transposed convolution that multiplies the side by ``factor`` exactly (kernel 2f, padding f/2)."""
    if factor == 1:
        return nn.Conv2d(in_ch, out_ch, 3, padding=1)
    if factor % 2:
        return nn.ConvTranspose2d(in_ch, out_ch, factor, stride=factor)
    return nn.ConvTranspose2d(in_ch, out_ch, 2 * factor, stride=factor, padding=factor // 2)


class LatentDecoder(nn.Module):
    """Patch tokens (B, P, D) on a square g x g grid -> image (B, 3, g*prod(f), g*prod(f)) in [0, 1]."""

    def __init__(self, config: DecoderConfig, embed_dim: int):
        super().__init__()
        self.config = config
        c = config.channels
        layers: list[nn.Module] = [nn.Conv2d(embed_dim, c, 3, padding=1)]
        layers.extend(DecoderResBlock(c, config.res_channels) for _ in range(config.num_res_blocks))
        layers.append(nn.ReLU())
        widths = [c] + [max(c // 2 ** (i + 1), 32) for i in range(len(config.upsample_factors))]
        for i, f in enumerate(config.upsample_factors):
            last = i == len(config.upsample_factors) - 1
            layers.append(_upsample(widths[i], 3 if last else widths[i + 1], f))
            if not last:
                layers.append(nn.ReLU())
        self.net = nn.Sequential(*layers)

    def forward(self, tokens: Tensor) -> Tensor:
        b, p, d = tokens.shape
        g = math.isqrt(p)
        if g * g != p:
            raise ValueError(f"decoder expects a square token grid, got {p} tokens")
        x = tokens.transpose(1, 2).reshape(b, d, g, g)  # (B, D, g, g)
        return torch.sigmoid(self.net(x))  # (B, 3, H, W)

    @property
    def last_layer_weight(self) -> Tensor:
        """Weight of the output layer, for the adaptive GAN weight."""
        return self.net[-1].weight


class PatchDiscriminator(nn.Module):
    """PatchGAN (pix2pix / taming): ``num_layers`` stride-2 convs of width ndf * 2^i -> logits map."""

    def __init__(self, ndf: int = 64, num_layers: int = 3):
        super().__init__()
        layers: list[nn.Module] = [nn.Conv2d(3, ndf, 4, stride=2, padding=1), nn.LeakyReLU(0.2, inplace=True)]
        mult = 1
        for n in range(1, num_layers + 1):
            prev, mult = mult, min(2**n, 8)
            stride = 2 if n < num_layers else 1
            layers += [
                nn.Conv2d(ndf * prev, ndf * mult, 4, stride=stride, padding=1, bias=False),
                nn.GroupNorm(min(32, ndf * mult), ndf * mult),
                nn.LeakyReLU(0.2, inplace=True),
            ]
        layers.append(nn.Conv2d(ndf * mult, 1, 4, stride=1, padding=1))
        self.net = nn.Sequential(*layers)

    def forward(self, images: Tensor) -> Tensor:
        """images (B, 3, H, W) in [0, 1] -> patch logits (B, 1, h, w)."""
        return self.net(images * 2.0 - 1.0)
