"""A small convolutional encoder trained with its decoder on the dataset's own frames.

Used where no pretrained weights are reachable (the simulated benchmark, users without Hub access).
Objective (see ``world_model.losses.reconstruction_loss``): autoencoding with L1 plus an L1 term on Sobel
image gradients. L1 keeps colours and large shapes; the gradient term weights the few pixels that carry
task state (marks on the board, the outline of a contact imprint) that a plain pixel loss averages away,
which is the failure the paper's RAE loss addresses, without needing a pretrained perceptual network. The
output tokens pass through a LayerNorm without affine parameters, so every token has zero mean and unit
variance per feature vector: the dynamics then regresses targets of a fixed scale, and a latent MSE means
the same thing across encoders and runs.
"""

from __future__ import annotations

from torch import Tensor, nn

from lerobot_vital.world_model.configuration import EncoderConfig
from lerobot_vital.world_model.encoders.base import ObservationEncoder


class ResBlock(nn.Module):
    """GroupNorm-SiLU-conv residual block, (B, C, H, W) -> (B, C, H, W)."""

    def __init__(self, channels: int, hidden: int | None = None):
        super().__init__()
        hidden = hidden or channels
        self.block = nn.Sequential(
            nn.GroupNorm(min(8, channels), channels),
            nn.SiLU(),
            nn.Conv2d(channels, hidden, 3, padding=1),
            nn.GroupNorm(min(8, hidden), hidden),
            nn.SiLU(),
            nn.Conv2d(hidden, channels, 1),
        )

    def forward(self, x: Tensor) -> Tensor:
        return x + self.block(x)


class TrainableConvEncoder(ObservationEncoder):
    """(B, 3, S, S) -> (B, (S / 2**n)^2, embed_dim) tokens; the tactile window keeps only its last frame."""

    trainable = True

    def __init__(self, config: EncoderConfig):
        super().__init__(config)
        c = config.channels
        layers: list[nn.Module] = [nn.Conv2d(3, c, 3, padding=1)]
        for _ in range(config.num_downsamples):
            layers.append(nn.Conv2d(c, c, 4, stride=2, padding=1))
            layers.extend(ResBlock(c) for _ in range(config.num_res_blocks))
        layers.extend([nn.GroupNorm(min(8, c), c), nn.SiLU(), nn.Conv2d(c, config.embed_dim, 1)])
        self.net = nn.Sequential(*layers)
        self.norm = nn.LayerNorm(config.embed_dim, elementwise_affine=False)

    @property
    def num_frames(self) -> int:
        return 1

    def forward(self, frames: Tensor, background: Tensor | None = None) -> Tensor:
        if frames.dim() == 5:
            frames = frames[:, -1]  # newest frame of a tactile window
        x = self.resize(frames) * 2.0 - 1.0  # (B, 3, S, S) in [-1, 1]
        feats = self.net(x)  # (B, D, g, g)
        tokens = feats.flatten(2).transpose(1, 2)  # (B, g*g, D), row-major
        return self.norm(tokens)
