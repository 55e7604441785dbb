"""``VitalWorldModel``: encoders + latent dynamics + decoders + normalisation statistics."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file
from torch import Tensor, nn

from lerobot_vital.steering.interfaces import STATE_KEY, Latents, LatentWorldModel
from lerobot_vital.world_model.configuration import VitalWorldModelConfig
from lerobot_vital.world_model.decoders import LatentDecoder
from lerobot_vital.world_model.dynamics import LatentDynamics
from lerobot_vital.world_model.encoders import ObservationEncoder, make_encoder

MODEL_TYPE = "vital_world_model"
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"
CARD_NAME = "README.md"
BACKGROUND_SUFFIX = ".background"


def _safe_std(std: Tensor) -> Tensor:
    """Constant dimensions are centred but not scaled (dividing by ~0 would blow up at inference)."""
    return torch.where(std < 1e-6, torch.ones_like(std), std)


class VitalWorldModel(LatentWorldModel):
    """The paper's visuo-tactile latent world model behind :class:`LatentWorldModel`.

    ``encode`` -> latents {image key: (B, P, D), state key: (B, S) raw}; ``step`` predicts one F-action
    block ahead from raw actions (B, F, A) and is differentiable with respect to them; ``decode`` maps
    image latents to (B, 3, H, W) in [0, 1].
    """

    def __init__(self, config: VitalWorldModelConfig):
        super().__init__()
        self.config = config
        self.camera_keys = list(config.camera_keys)
        self.tactile_key = config.tactile_key
        self.block_size = config.block_size
        self.action_dim = config.action_dim
        self.state_key = config.state_key
        self.image_keys = config.image_keys

        self.rgb_encoder: ObservationEncoder | None = (
            make_encoder(config.rgb_encoder) if self.camera_keys else None
        )
        self.tactile_encoder: ObservationEncoder | None = (
            make_encoder(config.tactile_encoder) if self.tactile_key else None
        )
        shapes = [(self.encoder_for(k).num_patches, self.encoder_for(k).token_dim) for k in self.image_keys]
        self.dynamics = LatentDynamics(
            config.dynamics,
            shapes,
            action_input_dim=config.block_size * config.action_dim,
            state_dim=config.state_dim,
        )
        self.rgb_decoder = (
            LatentDecoder(config.rgb_decoder, config.rgb_encoder.token_dim) if self.camera_keys else None
        )
        self.tactile_decoder = (
            LatentDecoder(config.tactile_decoder, config.tactile_encoder.token_dim)
            if self.tactile_key
            else None
        )
        self.register_buffer("action_mean", torch.zeros(config.action_dim))
        self.register_buffer("action_std", torch.ones(config.action_dim))
        self.register_buffer("state_mean", torch.zeros(config.state_dim))
        self.register_buffer("state_std", torch.ones(config.state_dim))
        self.register_buffer("tactile_background", torch.zeros(0), persistent=False)

    # ------------------------------------------------------------------ helpers
    def encoder_for(self, key: str) -> ObservationEncoder:
        enc = self.tactile_encoder if key == self.tactile_key else self.rgb_encoder
        if enc is None or key not in self.image_keys:
            raise KeyError(f"{key!r} is not an image key of this world model; image keys: {self.image_keys}")
        return enc

    def decoder_for(self, key: str) -> LatentDecoder:
        dec = self.tactile_decoder if key == self.tactile_key else self.rgb_decoder
        if dec is None or key not in self.image_keys:
            raise KeyError(f"{key!r} is not an image key of this world model; image keys: {self.image_keys}")
        return dec

    def set_normalization_stats(
        self, action_mean: Tensor, action_std: Tensor, state_mean: Tensor, state_std: Tensor
    ) -> None:
        """Dataset mean / std of actions (A,) and states (S,)."""
        for name, value, dim in (
            ("action_mean", action_mean, self.action_dim),
            ("action_std", action_std, self.action_dim),
            ("state_mean", state_mean, self.config.state_dim),
            ("state_std", state_std, self.config.state_dim),
        ):
            value = torch.as_tensor(value, dtype=torch.float32).flatten()
            if value.numel() != dim:
                raise ValueError(f"{name} has {value.numel()} entries, expected {dim}")
            if name.endswith("std"):
                value = _safe_std(value)
            getattr(self, name).copy_(value)

    def set_tactile_background(self, frame: Tensor | None) -> None:
        """No-contact tactile frame (3, H, W) in [0, 1] used by encoders that subtract a background."""
        self.tactile_background = torch.zeros(0) if frame is None else frame.detach().clone()

    def normalize_actions(self, actions: Tensor) -> Tensor:
        return (actions - self.action_mean) / self.action_std

    def normalize_state(self, state: Tensor) -> Tensor:
        return (state - self.state_mean) / self.state_std

    def unnormalize_state(self, state: Tensor) -> Tensor:
        return state * self.state_std + self.state_mean

    # ------------------------------------------------------------------ LatentWorldModel
    def encode_key(self, key: str, images: Tensor, background: Tensor | None = None) -> Tensor:
        """One image key's frames (B, 3, H, W) | (B, T, 3, H, W) -> tokens (B, P, D), with gradients."""
        enc = self.encoder_for(key)
        if key == self.tactile_key and background is None and self.tactile_background.numel():
            background = self.tactile_background
        return enc(images.float(), background=background if enc.uses_background else None)

    @torch.no_grad()
    def encode(self, observation: dict[str, Tensor]) -> Latents:
        missing = [k for k in [*self.image_keys, self.state_key] if k not in observation]
        if missing:
            raise KeyError(f"observation lacks {missing}; it has {sorted(observation)}")
        latents: Latents = {}
        if self.camera_keys:
            frames = [observation[k] for k in self.camera_keys]
            if frames[0].dim() == 5:
                frames = [f[:, -1] for f in frames]
            b = frames[0].shape[0]
            tokens = self.encode_key(self.camera_keys[0], torch.cat(frames, dim=0))  # (C*B, P, D)
            for i, key in enumerate(self.camera_keys):
                latents[key] = tokens[i * b : (i + 1) * b]
        if self.tactile_key:
            latents[self.tactile_key] = self.encode_key(
                self.tactile_key,
                observation[self.tactile_key],
                observation.get(self.tactile_key + BACKGROUND_SUFFIX),
            )
        latents[STATE_KEY if self.state_key == STATE_KEY else self.state_key] = observation[
            self.state_key
        ].float()
        return latents

    def step(self, latents: Latents, actions: Tensor) -> Latents:
        if actions.dim() != 3 or actions.shape[1:] != (self.block_size, self.action_dim):
            raise ValueError(
                f"actions must be (B, {self.block_size}, {self.action_dim}) raw, got {tuple(actions.shape)}"
            )
        missing = [k for k in [*self.image_keys, self.state_key] if k not in latents]
        if missing:
            raise KeyError(f"latents lack {missing}; they have {sorted(latents)}")
        b = actions.shape[0]
        dtype = self.action_mean.dtype

        def batch(x: Tensor) -> Tensor:
            x = x.to(dtype)
            return x.expand(b, *x.shape[1:]) if x.shape[0] == 1 and b > 1 else x

        tokens = [batch(latents[k]).unsqueeze(1) for k in self.image_keys]  # (B, 1, P, D) each
        state = self.normalize_state(batch(latents[self.state_key])).unsqueeze(1)  # (B, 1, S)
        act = self.normalize_actions(actions.to(dtype)).flatten(1).unsqueeze(1)  # (B, 1, F*A)
        preds, next_state = self.dynamics(tokens, act, state)
        out: Latents = dict(zip(self.image_keys, preds, strict=True))
        out[self.state_key] = self.unnormalize_state(next_state)
        return out

    def decode(self, latents: Latents, keys: list[str] | None = None) -> dict[str, Tensor]:
        keys = self.image_keys if keys is None else keys
        out: dict[str, Tensor] = {}
        cams = [k for k in keys if k in self.camera_keys]
        if cams:  # one batched pass through the shared RGB decoder
            b = latents[cams[0]].shape[0]
            images = self.rgb_decoder(torch.cat([latents[k].float() for k in cams], dim=0))
            for i, key in enumerate(cams):
                out[key] = images[i * b : (i + 1) * b]
        for key in keys:
            if key == self.tactile_key:
                out[key] = self.tactile_decoder(latents[key].float())
            elif key not in self.camera_keys:
                raise KeyError(f"cannot decode {key!r}; image keys: {self.image_keys}")
        if self.state_key in latents:
            out[self.state_key] = latents[self.state_key]
        return out

    # ------------------------------------------------------------------ persistence
    def _skipped_prefixes(self) -> list[str]:
        """Frozen pretrained encoders are reloaded from their own checkpoints, not re-saved."""
        prefixes = []
        if self.rgb_encoder is not None and self.config.rgb_encoder.pretrained_path:
            prefixes.append("rgb_encoder.")
        if self.tactile_encoder is not None and self.config.tactile_encoder.pretrained_path:
            prefixes.append("tactile_encoder.")
        return prefixes

    def save_pretrained(self, save_directory: str | Path, card_data: dict[str, Any] | None = None) -> Path:
        """Write ``config.json`` (type ``vital_world_model``), ``model.safetensors`` and a README card."""
        path = Path(save_directory)
        path.mkdir(parents=True, exist_ok=True)
        skip = self._skipped_prefixes()
        state = {
            k: v.detach().cpu().contiguous()
            for k, v in self.state_dict().items()
            if not any(k.startswith(p) for p in skip)
        }
        save_file(state, str(path / WEIGHTS_NAME), metadata={"format": "pt", "type": MODEL_TYPE})
        (path / CONFIG_NAME).write_text(json.dumps({"type": MODEL_TYPE, **self.config.to_dict()}, indent=2))
        (path / CARD_NAME).write_text(model_card(self, card_data or {}))
        return path

    @classmethod
    def from_pretrained(
        cls, path_or_hub_id: str | Path, revision: str | None = None, map_location: str | torch.device = "cpu"
    ) -> VitalWorldModel:
        """Load from a directory written by :meth:`save_pretrained` or from a Hub model repo."""
        path = Path(path_or_hub_id).expanduser()
        if not path.is_dir():
            if path.exists() or str(path_or_hub_id).startswith((".", "/")):
                raise FileNotFoundError(f"world-model directory not found: {path}")
            from huggingface_hub import snapshot_download

            path = Path(snapshot_download(str(path_or_hub_id), revision=revision))
        config_file = path / CONFIG_NAME
        if not config_file.is_file():
            raise FileNotFoundError(f"{path} has no {CONFIG_NAME}")
        data = json.loads(config_file.read_text())
        if data.get("type") != MODEL_TYPE:
            raise ValueError(f"{config_file} has type {data.get('type')!r}, expected {MODEL_TYPE!r}")
        model = cls(VitalWorldModelConfig.from_dict(data))
        state = load_file(str(path / WEIGHTS_NAME), device=str(map_location))
        missing, unexpected = model.load_state_dict(state, strict=False)
        skip = model._skipped_prefixes()
        missing = [k for k in missing if not any(k.startswith(p) for p in skip)]
        if missing or unexpected:
            raise RuntimeError(
                f"{path / WEIGHTS_NAME}: missing keys {missing[:8]}, unexpected {unexpected[:8]}"
            )
        return model.to(map_location)

    def push_to_hub(
        self,
        repo_id: str,
        private: bool = False,
        commit_message: str = "Upload ViTaL world model",
        **card: Any,
    ) -> str:
        """Save to a temporary directory and upload it as a model repo; returns the commit URL."""
        from huggingface_hub import HfApi

        api = HfApi()
        api.create_repo(repo_id, private=private, exist_ok=True, repo_type="model")
        with tempfile.TemporaryDirectory() as tmp:
            self.save_pretrained(tmp, card_data=card)
            info = api.upload_folder(repo_id=repo_id, folder_path=tmp, commit_message=commit_message)
        return str(info)


def model_card(model: VitalWorldModel, card_data: dict[str, Any]) -> str:
    """Markdown model card with the architecture, normalisation and any training / evaluation numbers."""
    cfg = model.config
    n_params = sum(p.numel() for p in model.parameters())
    n_dyn = sum(p.numel() for p in model.dynamics.parameters())
    lines = [
        "---",
        "library_name: lerobot",
        "tags: [lerobot, robotics, world-model, tactile, vital]",
        "---",
        "# ViTaL visuo-tactile latent world model",
        "",
        "Action-conditioned latent dynamics over blocks of "
        f"F={cfg.block_size} actions (A={cfg.action_dim}), used by ViTaL to imagine candidate futures.",
        "",
        f"- cameras: {cfg.camera_keys or 'none (tactile-only)'}",
        f"- tactile: {cfg.tactile_key or 'none (vision-only)'}",
        f"- RGB encoder: {cfg.rgb_encoder.type} ({cfg.rgb_encoder.num_patches} x {cfg.rgb_encoder.token_dim})",
        f"- tactile encoder: {cfg.tactile_encoder.type} "
        f"({cfg.tactile_encoder.num_patches} x {cfg.tactile_encoder.token_dim}, window {cfg.tactile_window})",
        f"- dynamics: token dim {model.dynamics.token_dim}, depth {cfg.dynamics.depth}, "
        f"{cfg.dynamics.num_heads} x {cfg.dynamics.head_dim} heads, MLP {cfg.dynamics.mlp_dim}, "
        f"{n_dyn / 1e6:.2f}M parameters ({n_params / 1e6:.2f}M in total)",
        f"- decoded image size: {cfg.image_size} x {cfg.image_size}",
        "",
        "```python",
        "from lerobot_vital.world_model import load_world_model",
        "wm = load_world_model('<this repo or directory>')",
        "z = wm.encode(observation)            # {key: (B, P, D), 'observation.state': (B, S)}",
        "z_next = wm.step(z, actions)          # actions (B, F, A) raw",
        "frames = wm.decode(z_next)            # {key: (B, 3, H, W)}",
        "```",
    ]
    if card_data:
        lines += [
            "",
            "## Training and evaluation",
            "",
            "```json",
            json.dumps(card_data, indent=2, default=str),
            "```",
        ]
    return "\n".join(lines) + "\n"


def load_world_model(path: str | Path, map_location: str | torch.device = "cpu") -> VitalWorldModel:
    """Load a saved :class:`VitalWorldModel` (directory or Hub id) in eval mode."""
    model = VitalWorldModel.from_pretrained(path, map_location=map_location)
    return model.eval()


def trainable_parameters(module: nn.Module | None) -> list[nn.Parameter]:
    return [] if module is None else [p for p in module.parameters() if p.requires_grad]
