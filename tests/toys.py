"""Small, fully differentiable stand-ins for the world model and verifiers, and a tiny diffusion policy.

They implement the real interfaces with known closed-form behaviour, so steering tests can check exact
properties (which candidate must win, which direction the guidance must move) in a fraction of a second.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from torch import Tensor, nn

from lerobot_vital.steering.interfaces import (
    STATE_KEY,
    LatentVisualVerifier,
    LatentWorldModel,
    TactileVerifier,
    VisualVerifier,
)

FRONT, WRIST, GEL = "observation.images.front", "observation.images.wrist", "observation.images.gelsight"
IMAGE_SIZE = 32
ACTION_DIM, STATE_DIM = 7, 8


def make_tiny_diffusion_policy(
    directory: Path, n_obs_steps: int = 1, cameras: tuple[str, ...] = (FRONT, WRIST), seed: int = 0
) -> Path:
    """Save a random-weight LeRobot diffusion policy with its processors (what lerobot-train writes)."""
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    from lerobot_vital.experiment.base_policy import save_untrained_policy

    torch.manual_seed(seed)
    inputs = {k: PolicyFeature(type=FeatureType.VISUAL, shape=(3, IMAGE_SIZE, IMAGE_SIZE)) for k in cameras}
    inputs[STATE_KEY] = PolicyFeature(type=FeatureType.STATE, shape=(STATE_DIM,))
    cfg = DiffusionConfig(
        input_features=inputs,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(ACTION_DIM,))},
        n_obs_steps=n_obs_steps,
        horizon=16,
        n_action_steps=8,
        down_dims=(16, 32),
        diffusion_step_embed_dim=16,
        spatial_softmax_num_keypoints=8,
        pretrained_backbone_weights=None,
        use_group_norm=True,
        crop_shape=None,
        noise_scheduler_type="DDIM",
        num_inference_steps=8,
        device="cpu",
        push_to_hub=False,
    )
    return save_untrained_policy(cfg, directory, action_range=2.0)


def text_vector(text: str, dim: int) -> Tensor:
    """A fixed pseudo-random unit vector per phrase."""
    seed = int(hashlib.sha256(text.encode()).hexdigest()[:8], 16)
    v = torch.randn(dim, generator=torch.Generator().manual_seed(seed))
    return v / v.norm()


class ToyWorldModel(LatentWorldModel):
    """Latents are 2x2 average-pooled images (4 tokens x 3); a step adds a linear map of the actions."""

    def __init__(self, tactile: bool = True, block_size: int = 8, action_dim: int = ACTION_DIM) -> None:
        super().__init__()
        self.camera_keys = [FRONT, WRIST]
        self.tactile_key = GEL if tactile else None
        self.block_size, self.action_dim = block_size, action_dim
        g = torch.Generator().manual_seed(0)
        self.effect = nn.Parameter(0.05 * torch.randn(block_size * action_dim, 4 * 3, generator=g))
        self.state_effect = nn.Parameter(0.05 * torch.randn(block_size * action_dim, STATE_DIM, generator=g))
        self.encode_calls = 0

    def _image_keys(self) -> list[str]:
        return self.camera_keys + ([self.tactile_key] if self.tactile_key else [])

    def encode(self, observation):
        self.encode_calls += 1
        self.last_observation = observation
        out = {}
        for key in self._image_keys():
            img = observation[key]
            img = img[:, -1] if img.dim() == 5 else img  # tactile window: keep the last frame
            out[key] = nn.functional.adaptive_avg_pool2d(img, 2).flatten(2).transpose(1, 2)  # (B, 4, 3)
        out[STATE_KEY] = observation[STATE_KEY]
        return out

    def step(self, latents, actions):
        flat = actions.reshape(actions.shape[0], -1)
        delta = torch.tanh(flat @ self.effect).view(-1, 4, 3)
        out = {k: (latents[k] + delta).clamp(0, 1) if k != STATE_KEY else latents[k] for k in latents}
        out[STATE_KEY] = latents[STATE_KEY] + torch.tanh(flat @ self.state_effect)
        return out

    def decode(self, latents, keys=None):
        keys = keys or self._image_keys()
        out = {}
        for key in keys:
            grid = latents[key].transpose(1, 2).reshape(-1, 3, 2, 2)
            out[key] = nn.functional.interpolate(grid, size=(IMAGE_SIZE, IMAGE_SIZE), mode="nearest")
        return out


class ToyVisualVerifier(VisualVerifier):
    """Score = mean red channel of the frame (in [0, 1]); counts batched calls."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[int] = []
        self.observed = 0
        self.resets = 0

    def observe(self, frame):
        self.observed += 1

    def reset(self):
        self.resets += 1

    def score(self, frames, text):
        self.calls.append(frames.shape[0])
        return frames[:, 0].mean(dim=(1, 2)).clamp(0, 1)


class ToyLatentVerifier(LatentVisualVerifier):
    """Score = sigmoid(first chunk's mean front token + final state sum); records the trajectories scored."""

    latent_keys = [FRONT, STATE_KEY]
    num_chunks = 2

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[list] = []

    def score_latents(self, trajectory, text):
        self.calls.append(trajectory)
        first, final = trajectory[-2], trajectory[-1]
        return torch.sigmoid(first[FRONT].mean(dim=(1, 2)) + final[STATE_KEY].sum(-1))


class ToyTactileVerifier(TactileVerifier):
    """Embedding = linear map of the mean tactile token into a 16-d text space."""

    def __init__(self, dim: int = 16) -> None:
        super().__init__()
        self.proj = nn.Linear(3, dim)
        self.text_calls = 0
        torch.manual_seed(1)
        nn.init.normal_(self.proj.weight)

    def _embed_text(self, text):
        self.text_calls += 1
        return text_vector(text, self.proj.out_features)

    def embed_tactile(self, tactile_latent):
        return self.proj(tactile_latent.mean(dim=1))


def load_script(relative_path: str):
    """A script outside the package (``examples/``, ``benchmarks/``) imported as a module, by its path from
    the repository root."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / relative_path
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def read_rrd(path) -> dict[str, dict[str, list]]:
    """entity path -> column -> values over the file's rows, in frame order (a finished file)."""
    import numpy as np
    from rerun.experimental import RrdReader

    merged: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(str(path)).store().stream():
        columns = chunk.to_record_batch().to_pydict()
        entity = merged.setdefault(chunk.entity_path, {})
        for name, values in columns.items():
            entity.setdefault(name, []).extend(values)
    for entity in merged.values():
        if "frame" in entity:
            order = np.argsort(entity["frame"], kind="stable")
            for name in entity:
                entity[name] = [entity[name][i] for i in order]
    return merged
