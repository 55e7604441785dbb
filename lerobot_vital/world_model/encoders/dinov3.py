"""DINOv3 ViT RGB encoder through transformers' ``DINOv3ViTModel`` (paper: ViT-B/16, 196 x 768)."""

from __future__ import annotations

import torch
from torch import Tensor

from lerobot_vital.world_model.configuration import EncoderConfig
from lerobot_vital.world_model.encoders.base import ObservationEncoder

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DINOV3_VITB16_ID = "facebook/dinov3-vitb16-pretrain-lvd1689m"


class DINOv3Encoder(ObservationEncoder):
    """(B, 3, H, W) in [0, 1] -> patch tokens (B, (S/16)^2, hidden) of ``last_hidden_state``.

    With ``pretrained_path`` (a local directory or a Hub id such as
    ``facebook/dinov3-vitb16-pretrain-lvd1689m``) the weights are loaded with ``from_pretrained`` and the
    trunk fields of the config are overwritten by the checkpoint's; otherwise a random model is built from
    the config fields (tests use hidden 32, 2 layers, 2 heads).
    """

    def __init__(self, config: EncoderConfig):
        super().__init__(config)
        from transformers import DINOv3ViTConfig, DINOv3ViTModel

        if config.pretrained_path:
            self.model = DINOv3ViTModel.from_pretrained(config.pretrained_path)
            hf = self.model.config
            config.hidden_size = hf.hidden_size
            config.num_layers = hf.num_hidden_layers
            config.num_heads = hf.num_attention_heads
            config.intermediate_size = hf.intermediate_size
            config.patch_size = hf.patch_size if isinstance(hf.patch_size, int) else hf.patch_size[0]
            config.num_register_tokens = hf.num_register_tokens
        else:
            hf = DINOv3ViTConfig(
                hidden_size=config.hidden_size,
                intermediate_size=config.intermediate_size,
                num_hidden_layers=config.num_layers,
                num_attention_heads=config.num_heads,
                patch_size=config.patch_size,
                image_size=config.image_size,
                num_register_tokens=config.num_register_tokens,
            )
            self.model = DINOv3ViTModel(hf)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, frames: Tensor, background: Tensor | None = None) -> Tensor:
        if frames.dim() == 5:
            frames = frames[:, -1]
        x = (self.resize(frames) - self.mean) / self.std  # (B, 3, S, S)
        hidden = self.model(pixel_values=x).last_hidden_state  # (B, 1 + R + P, hidden)
        return hidden[:, 1 + self.config.num_register_tokens :]  # (B, P, hidden)
