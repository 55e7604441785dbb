"""AnyTouch 2 tactile encoder (TactileVideoMAE), re-implemented to load the published state dict.

Layout of ``checkpoint-4frames.pth`` (after dropping ``decoder`` / ``mask_token`` keys and stripping the
``touch_mae_model.`` prefix, as the official loader does): the vision tower of CLIP ViT-B/16 with
transformers' submodule names under ``touch_model.`` (``embeddings.{class_embedding, patch_embedding,
position_embedding}``, ``pre_layrnorm``, ``encoder.layers.{i}.{self_attn.{q,k,v,out}_proj, layer_norm1,
mlp.fc1, mlp.fc2, layer_norm2}``, ``post_layernorm``), the patch embedding a bias-free Conv3d over
(2, 16, 16) tubelets, ``touch_projection`` (768 -> 512, no bias), ``sensor_token`` (20, 5, 768) and the
non-trainable ``new_position_ids`` (1, 393). Sequence: CLS, 5 sensor tokens, 2 x 196 patches (time-major).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from lerobot_vital.world_model.configuration import EncoderConfig
from lerobot_vital.world_model.encoders.base import ObservationEncoder

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
BACKGROUND_OFFSET = 130.0 / 255.0
CHECKPOINT_PREFIX = "touch_mae_model."
ANYTOUCH2_REPO_ID = "xxuan01/AnyTouch2-Model"
ANYTOUCH2_FILENAME = "checkpoint-4frames.pth"
SENSOR_IDS = {
    "gelsight": 0,
    "digit": 1,
    "gelslim": 2,
    "gelsight_mini": 3,
    "duragel": 4,
    "dm": 5,
    "universal": -1,
}


class _Attention(nn.Module):
    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor) -> Tensor:
        b, n, d = x.shape
        h = self.num_heads

        def split(t: Tensor) -> Tensor:
            return t.view(b, n, h, d // h).transpose(1, 2)  # (B, h, N, d/h)

        out = F.scaled_dot_product_attention(
            split(self.q_proj(x)), split(self.k_proj(x)), split(self.v_proj(x))
        )
        return self.out_proj(out.transpose(1, 2).reshape(b, n, d))


class _MLP(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(F.gelu(self.fc1(x)))  # exact GELU (DataComp CLIP)


class _EncoderLayer(nn.Module):
    def __init__(self, dim: int, num_heads: int, hidden: int):
        super().__init__()
        self.layer_norm1 = nn.LayerNorm(dim, eps=1e-5)
        self.self_attn = _Attention(dim, num_heads)
        self.layer_norm2 = nn.LayerNorm(dim, eps=1e-5)
        self.mlp = _MLP(dim, hidden)

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.self_attn(self.layer_norm1(x))
        return x + self.mlp(self.layer_norm2(x))


class _Encoder(nn.Module):
    def __init__(self, dim: int, depth: int, num_heads: int, hidden: int):
        super().__init__()
        self.layers = nn.ModuleList(_EncoderLayer(dim, num_heads, hidden) for _ in range(depth))

    def forward(self, x: Tensor) -> Tensor:
        for layer in self.layers:
            x = layer(x)
        return x


class _Embeddings(nn.Module):
    def __init__(self, dim: int, patch_size: int, tubelet: int, num_positions: int):
        super().__init__()
        self.class_embedding = nn.Parameter(torch.zeros(dim))
        self.patch_embedding = nn.Conv3d(
            3,
            dim,
            kernel_size=(tubelet, patch_size, patch_size),
            stride=(tubelet, patch_size, patch_size),
            bias=False,
        )
        self.position_embedding = nn.Embedding(num_positions, dim)


class _TouchModel(nn.Module):
    def __init__(
        self, dim: int, depth: int, num_heads: int, hidden: int, patch: int, tubelet: int, npos: int
    ):
        super().__init__()
        self.embeddings = _Embeddings(dim, patch, tubelet, npos)
        self.pre_layrnorm = nn.LayerNorm(dim, eps=1e-5)  # (sic) the CLIP checkpoint name
        self.encoder = _Encoder(dim, depth, num_heads, hidden)
        self.post_layernorm = nn.LayerNorm(dim, eps=1e-5)


class AnyTouch2Model(nn.Module):
    """The TactileVideoMAE encoder with the published checkpoint's parameter names.

    ``forward(pixel_values (B, 3, T, S, S) CLIP-normalised)`` -> (tokens (B, 1 + K + T/2 * P, proj),
    pooled (B, proj)), where the pooled CLS projection is the text-aligned embedding.
    """

    def __init__(self, config: EncoderConfig):
        super().__init__()
        self.config = config
        dim = config.hidden_size
        grid = config.image_size // config.patch_size
        self.num_image_patches = grid * grid * (config.num_frames // config.tubelet_size)
        self.touch_model = _TouchModel(
            dim,
            config.num_layers,
            config.num_heads,
            config.intermediate_size,
            config.patch_size,
            config.tubelet_size,
            self.num_image_patches + 1,
        )
        self.touch_projection = nn.Linear(dim, config.projection_dim, bias=False)
        self.sensor_token = nn.Parameter(torch.zeros(config.num_sensor_types, config.num_sensor_tokens, dim))
        self.new_position_ids = nn.Parameter(
            torch.arange(self.num_image_patches + 1, dtype=torch.int64).unsqueeze(0), requires_grad=False
        )
        nn.init.normal_(self.touch_model.embeddings.class_embedding, std=dim**-0.5)
        nn.init.normal_(self.touch_model.embeddings.position_embedding.weight, std=0.02)
        nn.init.normal_(self.sensor_token, std=0.02)

    def forward(self, pixel_values: Tensor, sensor_type: int | Tensor = 0) -> tuple[Tensor, Tensor]:
        emb = self.touch_model.embeddings
        b = pixel_values.shape[0]
        patches = emb.patch_embedding(pixel_values.to(emb.patch_embedding.weight.dtype))  # (B, D, T', g, g)
        patches = patches.flatten(2).transpose(1, 2)  # (B, T'*g*g, D), time-major
        pos = emb.position_embedding(self.new_position_ids)  # (1, 1 + T'*g*g, D)
        cls = (emb.class_embedding + pos[:, 0]).expand(b, 1, -1)  # (B, 1, D)
        if isinstance(sensor_type, int):
            sensor = self.sensor_token[sensor_type].expand(b, -1, -1)  # (B, K, D)
        else:
            sensor = self.sensor_token[sensor_type]  # (B, K, D)
        x = torch.cat([cls, sensor, patches + pos[:, 1:]], dim=1)  # (B, 1 + K + T'*g*g, D)
        x = self.touch_model.encoder(self.touch_model.pre_layrnorm(x))
        tokens = self.touch_projection(self.touch_model.post_layernorm(x))
        pooled = self.touch_projection(self.touch_model.post_layernorm(x[:, 0]))
        return tokens, pooled


def resolve_checkpoint(path_or_id: str) -> Path:
    """A local ``.pth`` file, a directory holding ``checkpoint-4frames.pth``, or a Hub repo id."""
    path = Path(path_or_id).expanduser()
    if path.is_file():
        return path
    if path.is_dir():
        candidate = path / ANYTOUCH2_FILENAME
        if not candidate.is_file():
            raise FileNotFoundError(f"{path} has no {ANYTOUCH2_FILENAME}; found {sorted(os.listdir(path))}")
        return candidate
    from huggingface_hub import hf_hub_download

    repo_id, _, filename = path_or_id.partition(":")
    return Path(hf_hub_download(repo_id, filename or ANYTOUCH2_FILENAME))


def load_anytouch2_state_dict(path_or_id: str) -> dict[str, Tensor]:
    """Read the published checkpoint with ``weights_only=True`` and apply the official key filtering."""
    raw = torch.load(resolve_checkpoint(path_or_id), map_location="cpu", weights_only=True)
    if isinstance(raw, dict) and "model" in raw and isinstance(raw["model"], dict):
        raw = raw["model"]
    state = {}
    for key, value in raw.items():
        if "decoder" in key or "mask_token" in key:
            continue
        state[key.removeprefix(CHECKPOINT_PREFIX)] = value
    return state


class AnyTouch2Encoder(ObservationEncoder):
    """Tactile window (B, T, 3, H, W) in [0, 1] -> last temporal slice of patch tokens (B, P, proj)."""

    uses_background = True

    def __init__(self, config: EncoderConfig):
        super().__init__(config)
        self.model = AnyTouch2Model(config)
        if config.pretrained_path:
            state = load_anytouch2_state_dict(config.pretrained_path)
            self.model.load_state_dict(state, strict=True)
        self.register_buffer("mean", torch.tensor(CLIP_MEAN).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(CLIP_STD).view(1, 1, 3, 1, 1), persistent=False)

    def preprocess(self, frames: Tensor, background: Tensor | None) -> Tensor:
        """(B, T, 3, H, W) in [0, 1] (+ background (B, 3, H, W) | (3, H, W)) -> (B, 3, T, S, S)."""
        x = self.window(frames)
        if self.config.background_subtraction and background is not None:
            bg = background if background.dim() == 4 else background.unsqueeze(0)
            x = (x - bg.unsqueeze(1) + BACKGROUND_OFFSET).clamp(0.0, 1.0)
        b, t = x.shape[:2]
        x = self.resize(x.flatten(0, 1)).view(b, t, 3, self.config.image_size, self.config.image_size)
        x = (x - self.mean) / self.std
        return x.permute(0, 2, 1, 3, 4)  # (B, 3, T, S, S)

    def embed(self, frames: Tensor, background: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """-> (all tokens (B, 1 + K + T'*P, proj), text-aligned CLS embedding (B, proj))."""
        return self.model(self.preprocess(frames, background), sensor_type=self.config.sensor_type)

    def forward(self, frames: Tensor, background: Tensor | None = None) -> Tensor:
        tokens, _ = self.embed(frames, background)
        return tokens[:, -self.num_patches :]  # newest temporal slice, (B, P, proj)
