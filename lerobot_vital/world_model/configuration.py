"""Configuration of the visuo-tactile latent world model (encoders, dynamics, decoders).

The dataclass defaults are the *simulated-benchmark* sizes (64x64 images, trainable encoders, a small
dynamics transformer) so that everything trains on a CPU; ``configs/world_model/paper.yaml`` holds the
paper's sizes (DINOv3 ViT-B/16 + AnyTouch 2, 384-d projections, 6 blocks of 16x64 heads).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

ENCODER_TYPES = ("trainable", "dinov3", "anytouch2")


@dataclass
class EncoderConfig:
    """One frozen-at-dynamics-time observation encoder: images -> patch tokens (B, P, D).

    Fields are grouped by encoder ``type``; the fields of the other types are ignored.
    """

    #: "trainable" (conv encoder trained with its decoder on the dataset's frames), "dinov3" (RGB, via
    #: transformers' DINOv3ViTModel) or "anytouch2" (GelSight, TactileVideoMAE state-dict layout).
    type: str = "trainable"
    #: pretrained weights: a local directory / file or a Hub id (dinov3: a DINOv3ViTModel checkpoint;
    #: anytouch2: ``checkpoint-4frames.pth``). None builds random weights from the fields below.
    pretrained_path: str | None = None
    #: square resolution the encoder sees; frames are resized to it (pretrained ViTs: 224).
    image_size: int = 64
    #: frames of a tactile window the encoder consumes (anytouch2: 4); RGB encoders use 1.
    num_frames: int = 1

    # --- trainable ---
    #: width of the conv trunk (doubling is not used: one width keeps it CPU-cheap).
    channels: int = 64
    #: stride-2 stages; the token grid is image_size / 2**num_downsamples per side (64 -> 8x8).
    num_downsamples: int = 3
    #: residual blocks after each downsampling stage.
    num_res_blocks: int = 1
    #: token dimension D of the trainable encoder's output.
    embed_dim: int = 64

    # --- dinov3 / anytouch2 transformer trunk (used when building from the config, e.g. tiny tests) ---
    hidden_size: int = 768
    num_layers: int = 12
    num_heads: int = 12
    intermediate_size: int = 3072
    patch_size: int = 16
    #: dinov3: register tokens after CLS.
    num_register_tokens: int = 4
    #: anytouch2: output dimension of ``touch_projection`` (the CLIP shared space).
    projection_dim: int = 512
    #: anytouch2: temporal size of the Conv3d tubelet.
    tubelet_size: int = 2
    #: anytouch2: sensor id of the learned sensor tokens (gelsight 0, digit 1, gelslim 2, gelsight_mini 3,
    #: duragel 4, dm 5).
    sensor_type: int = 0
    #: anytouch2: rows of ``sensor_token`` (20 in the published checkpoint) and tokens per sensor (5).
    num_sensor_types: int = 20
    num_sensor_tokens: int = 5
    #: anytouch2: subtract a no-contact background frame (the first frame of each episode when caching)
    #: and add 130/255 before CLIP normalisation.
    background_subtraction: bool = True

    def __post_init__(self) -> None:
        if self.type not in ENCODER_TYPES:
            raise ValueError(f"EncoderConfig.type={self.type!r}; expected one of {ENCODER_TYPES}")
        if self.type == "trainable" and self.image_size % (2**self.num_downsamples):
            raise ValueError(
                f"EncoderConfig.image_size={self.image_size} must be divisible by 2**num_downsamples="
                f"{2**self.num_downsamples}"
            )
        if self.type in ("dinov3", "anytouch2") and self.image_size % self.patch_size:
            raise ValueError(
                f"EncoderConfig.image_size={self.image_size} must be divisible by patch_size={self.patch_size}"
            )
        if self.type == "anytouch2" and self.num_frames % self.tubelet_size:
            raise ValueError(
                f"EncoderConfig.num_frames={self.num_frames} must be divisible by tubelet_size={self.tubelet_size}"
            )

    @property
    def grid_size(self) -> int:
        """Tokens per side of the patch grid this encoder outputs."""
        if self.type == "trainable":
            return self.image_size // (2**self.num_downsamples)
        return self.image_size // self.patch_size

    @property
    def num_patches(self) -> int:
        return self.grid_size**2

    @property
    def token_dim(self) -> int:
        """D of the encoder's output tokens."""
        return {"trainable": self.embed_dim, "dinov3": self.hidden_size, "anytouch2": self.projection_dim}[
            self.type
        ]


@dataclass
class DynamicsConfig:
    """The causal patch-level transformer (App. B.2 table); defaults are the simulated sizes."""

    #: per-modality projection to a common dimension (Linear + LayerNorm + ReLU); paper 384.
    proj_dim: int = 128
    #: hidden width of the two-layer action MLP (F*A -> hidden -> action_emb_dim).
    action_hidden_dim: int = 128
    #: action-block embedding; paper 64.
    action_emb_dim: int = 64
    #: transformer blocks; paper 6.
    depth: int = 4
    #: attention heads and dimension per head; paper 16 x 64.
    num_heads: int = 4
    head_dim: int = 32
    #: feed-forward hidden dimension (GELU); paper 2048.
    mlp_dim: int = 512
    #: dropout on embeddings, attention output and MLPs; paper 0.1.
    dropout: float = 0.1
    #: context frames the transformer attends over (frame-block causal mask); paper 1.
    num_hist: int = 1
    #: tokens per frame after padding/truncating every modality to a common grid; None = the largest
    #: modality's patch count (paper: 196).
    num_patches: int | None = None
    #: hidden width of each two-layer prediction head; None = the token dimension D_total.
    head_hidden_dim: int | None = None
    #: predict z_{t+1} - z_t instead of z_{t+1} (copying the input is then the zero-initialised start);
    #: the paper regresses the next embedding directly (False).
    predict_residual: bool = False

    def __post_init__(self) -> None:
        for name in ("proj_dim", "action_emb_dim", "depth", "num_heads", "head_dim", "mlp_dim", "num_hist"):
            if getattr(self, name) <= 0:
                raise ValueError(f"DynamicsConfig.{name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"DynamicsConfig.dropout must be in [0, 1), got {self.dropout}")


@dataclass
class DecoderConfig:
    """VQ-VAE-style latent-grid decoder (App. B.2): 3x3 input projection, residual blocks, upsampling."""

    #: channel width; paper 384.
    channels: int = 128
    #: residual blocks; paper 4.
    num_res_blocks: int = 2
    #: bottleneck channels inside each residual block; paper 128.
    res_channels: int = 64
    #: upsampling factor of each transposed convolution, product = image side / grid side
    #: (paper: 14 -> 56 -> 224 is (4, 4); simulated 8 -> 64 is (2, 2, 2)).
    upsample_factors: list[int] = field(default_factory=lambda: [2, 2, 2])

    def __post_init__(self) -> None:
        if not self.upsample_factors or any(f < 1 for f in self.upsample_factors):
            raise ValueError(f"DecoderConfig.upsample_factors must be positive, got {self.upsample_factors}")

    @property
    def total_upsample(self) -> int:
        out = 1
        for f in self.upsample_factors:
            out *= f
        return out


@dataclass
class VitalWorldModelConfig:
    """Visuo-tactile latent world model: encoders + dynamics + decoders.

    Input contract (LeRobot keys): each camera key -> (B, 3, H, W) float in [0, 1]; the tactile key ->
    (B, 3, H, W) or a window (B, T, 3, H, W) oldest first; ``state_key`` -> (B, state_dim). ``step`` takes
    raw actions (B, block_size, action_dim). Variants: vision-only (``tactile_key: null``), tactile-only
    (``camera_keys: []``).
    """

    #: RGB cameras, all encoded by ``rgb_encoder`` and decoded by ``rgb_decoder``.
    camera_keys: list[str] = field(
        default_factory=lambda: ["observation.images.front", "observation.images.wrist"]
    )
    #: tactile image key, or None for a vision-only model.
    tactile_key: str | None = "observation.images.gelsight"
    #: robot state key and dimension (ee xyz, quaternion wxyz, gripper width).
    state_key: str = "observation.state"
    state_dim: int = 8
    #: action key and dimension (6-DoF ee delta + gripper).
    action_key: str = "action"
    action_dim: int = 7
    #: actions per ``step`` (the paper's F = h = 8); also the frame skip between world-model frames.
    block_size: int = 8
    #: decoder output resolution (height = width).
    image_size: int = 64
    rgb_encoder: EncoderConfig = field(default_factory=EncoderConfig)
    tactile_encoder: EncoderConfig = field(default_factory=EncoderConfig)
    dynamics: DynamicsConfig = field(default_factory=DynamicsConfig)
    rgb_decoder: DecoderConfig = field(default_factory=DecoderConfig)
    tactile_decoder: DecoderConfig = field(default_factory=DecoderConfig)

    def __post_init__(self) -> None:
        if not self.camera_keys and self.tactile_key is None:
            raise ValueError("VitalWorldModelConfig needs at least one of camera_keys / tactile_key")
        if self.tactile_key is not None and self.tactile_key in self.camera_keys:
            raise ValueError(f"tactile_key={self.tactile_key!r} is also listed in camera_keys")
        if self.block_size <= 0 or self.action_dim <= 0 or self.state_dim <= 0:
            raise ValueError("block_size, action_dim and state_dim must be positive")
        if self.dynamics.num_hist != 1:
            raise ValueError(
                f"dynamics.num_hist={self.dynamics.num_hist}: VitalWorldModel.step conditions on one frame "
                "(the paper's history 1); the transformer itself supports longer frame-causal contexts"
            )
        for name in ("rgb", "tactile"):
            enc: EncoderConfig = getattr(self, f"{name}_encoder")
            dec: DecoderConfig = getattr(self, f"{name}_decoder")
            if enc.grid_size * dec.total_upsample != self.image_size:
                raise ValueError(
                    f"{name}_decoder.upsample_factors={dec.upsample_factors} turn the {enc.grid_size}x"
                    f"{enc.grid_size} grid of {name}_encoder into {enc.grid_size * dec.total_upsample} px, "
                    f"but image_size={self.image_size}"
                )

    @property
    def image_keys(self) -> list[str]:
        """All predicted image keys: cameras first, then the tactile key."""
        return list(self.camera_keys) + ([self.tactile_key] if self.tactile_key else [])

    @property
    def tactile_window(self) -> int:
        return self.tactile_encoder.num_frames if self.tactile_key else 1

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> VitalWorldModelConfig:
        data = {k: v for k, v in data.items() if k != "type"}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown VitalWorldModelConfig fields {unknown}; known: {sorted(known)}")
        sub = {
            "rgb_encoder": EncoderConfig,
            "tactile_encoder": EncoderConfig,
            "dynamics": DynamicsConfig,
            "rgb_decoder": DecoderConfig,
            "tactile_decoder": DecoderConfig,
        }
        kwargs = dict(data)
        for name, sub_cls in sub.items():
            if name in kwargs and isinstance(kwargs[name], dict):
                sub_known = {f.name for f in dataclasses.fields(sub_cls)}
                bad = sorted(set(kwargs[name]) - sub_known)
                if bad:
                    raise ValueError(f"unknown {name} fields {bad}; known: {sorted(sub_known)}")
                kwargs[name] = sub_cls(**kwargs[name])
        return cls(**kwargs)

    @classmethod
    def from_file(cls, path: str | Path) -> VitalWorldModelConfig:
        """Read a YAML (``configs/world_model/*.yaml``) or JSON (``config.json``) file."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"world-model config file not found: {path}")
        text = path.read_text()
        data = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
        if isinstance(data, dict) and "model" in data and isinstance(data["model"], dict):
            data = data["model"]
        return cls.from_dict(data or {})
