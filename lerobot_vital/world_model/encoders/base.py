"""Common interface of the observation encoders: images in [0, 1] -> patch tokens (B, P, D)."""

from __future__ import annotations

import abc

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_vital.world_model.configuration import EncoderConfig


class ObservationEncoder(nn.Module, abc.ABC):
    """Maps frames (B, 3, H, W) or windows (B, T, 3, H, W) in [0, 1] to tokens (B, P, D)."""

    #: whether gradients should flow into the encoder's weights during autoencoder training
    trainable: bool = False
    #: whether ``forward`` uses a no-contact ``background`` frame (AnyTouch 2)
    uses_background: bool = False

    def __init__(self, config: EncoderConfig):
        super().__init__()
        self.config = config

    @property
    def num_patches(self) -> int:
        return self.config.num_patches

    @property
    def token_dim(self) -> int:
        return self.config.token_dim

    @property
    def num_frames(self) -> int:
        return self.config.num_frames

    def window(self, frames: Tensor) -> Tensor:
        """Bring (B, 3, H, W) or (B, T, 3, H, W) to exactly (B, num_frames, 3, H, W).

        A single frame is repeated; a longer window keeps its newest ``num_frames`` frames.
        """
        if frames.dim() == 4:
            frames = frames.unsqueeze(1)
        if frames.dim() != 5 or frames.shape[2] != 3:
            raise ValueError(f"expected frames (B, 3, H, W) or (B, T, 3, H, W), got {tuple(frames.shape)}")
        t = frames.shape[1]
        if t >= self.num_frames:
            return frames[:, t - self.num_frames :]
        pad = frames[:, :1].expand(-1, self.num_frames - t, -1, -1, -1)
        return torch.cat([pad, frames], dim=1)

    def resize(self, images: Tensor) -> Tensor:
        """(N, 3, H, W) -> (N, 3, S, S) at the encoder's resolution."""
        size = self.config.image_size
        if images.shape[-2:] == (size, size):
            return images
        return F.interpolate(images, size=(size, size), mode="bilinear", align_corners=False, antialias=True)

    @abc.abstractmethod
    def forward(self, frames: Tensor, background: Tensor | None = None) -> Tensor:
        """frames (B, 3, H, W) | (B, T, 3, H, W) in [0, 1] -> tokens (B, P, D)."""
