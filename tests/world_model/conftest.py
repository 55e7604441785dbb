"""Tiny, seeded fixtures: a small world-model config and a LeRobotDataset of a moving blob."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_vital.world_model import DecoderConfig, DynamicsConfig, EncoderConfig, VitalWorldModelConfig

CAMS = ["observation.images.front", "observation.images.wrist"]
TACTILE = "observation.images.gelsight"


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)
    torch.manual_seed(0)


def tiny_config(**overrides) -> VitalWorldModelConfig:
    enc = dict(
        type="trainable", image_size=16, channels=16, num_downsamples=2, num_res_blocks=1, embed_dim=16
    )
    dec = dict(channels=16, num_res_blocks=1, res_channels=8, upsample_factors=[2, 2])
    kwargs = dict(
        camera_keys=list(CAMS),
        tactile_key=TACTILE,
        block_size=2,
        image_size=16,
        rgb_encoder=EncoderConfig(**enc),
        tactile_encoder=EncoderConfig(**enc),
        dynamics=DynamicsConfig(
            proj_dim=16,
            action_hidden_dim=16,
            action_emb_dim=8,
            depth=2,
            num_heads=2,
            head_dim=8,
            mlp_dim=32,
            dropout=0.0,
            predict_residual=True,
        ),
        rgb_decoder=DecoderConfig(**dec),
        tactile_decoder=DecoderConfig(**dec),
    )
    kwargs.update(overrides)
    return VitalWorldModelConfig(**kwargs)


def _render(pos: np.ndarray, size: int, color: tuple[float, float, float]) -> np.ndarray:
    yy, xx = np.mgrid[0:size, 0:size] / (size - 1)
    blob = np.exp(-((xx - pos[0]) ** 2 + (yy - pos[1]) ** 2) / 0.02)
    img = np.stack([blob * c for c in color], axis=-1) + 0.1
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def make_dataset(root, num_episodes: int = 4, length: int = 24, size: int = 16, with_tactile: bool = True):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }
    keys = CAMS + ([TACTILE] if with_tactile else [])
    for k in keys:
        features[k] = {"dtype": "image", "shape": (size, size, 3), "names": ["height", "width", "channels"]}
    ds = LeRobotDataset.create("test/tiny_wm", fps=10, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for _ in range(num_episodes):
        pos = rng.uniform(0.3, 0.7, size=2)
        vel = rng.uniform(-0.03, 0.03, size=2)
        for _t in range(length):
            action = np.zeros(7, dtype=np.float32)
            action[:2] = vel + rng.normal(0, 0.005, size=2)
            state = np.zeros(8, dtype=np.float32)
            state[:2], state[3] = pos, 1.0
            frame = {"observation.state": state, "action": action, "task": "move"}
            frame[CAMS[0]] = _render(pos, size, (1.0, 0.3, 0.2))
            frame[CAMS[1]] = _render(1 - pos, size, (0.2, 0.9, 0.4))
            if with_tactile:
                frame[TACTILE] = _render(pos[::-1], size, (0.5, 0.5, 1.0))
            ds.add_frame(frame)
            pos = np.clip(pos + action[:2], 0.05, 0.95)
        ds.save_episode()
    ds.finalize()
    return LeRobotDataset("test/tiny_wm", root=root)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("ds") / "tiny")


def random_branches(model, actions: np.ndarray, complete: np.ndarray, seed: int = 0):
    """Branches of ``actions`` (S, N, 2F, A) with random stored images and states at every point."""
    from lerobot_vital.verifiers.candidates import Branches

    rng = np.random.default_rng(seed)
    s, n = complete.shape
    size = model.config.image_size

    def point(lead):
        out = {k: rng.integers(0, 256, (*lead, 3, size, size), dtype=np.uint8) for k in model.image_keys}
        out[model.state_key] = rng.normal(size=(*lead, model.config.state_dim)).astype(np.float32)
        return out

    return Branches(point((s,)), point((s, n)), point((s, n)), actions.astype(np.float32), complete)
