"""The base diffusion policy of the simulated experiment, as ``lerobot-train`` arguments.

One table of ``DiffusionConfig`` overrides serves both the training command line and code that builds the
same architecture directly (benchmarks, tests), so the two cannot drift apart.
"""

from __future__ import annotations

import json
from typing import Any

FRONT, WRIST, GELSIGHT, STATE = (
    "observation.images.front",
    "observation.images.wrist",
    "observation.images.gelsight",
    "observation.state",
)

#: App. B.1 of the paper scaled for 2 CPU cores: 16-action chunks, 8 executed, 100 training timesteps,
#: 16 DDIM inference steps, squaredcos schedule, GroupNorm ResNet-18 trained from scratch (no Hub).
SIM_DIFFUSION_OVERRIDES: dict[str, Any] = {
    "n_obs_steps": 1,
    "horizon": 16,
    "n_action_steps": 8,
    "drop_n_last_frames": 8,  # horizon - n_action_steps - n_obs_steps + 1
    "down_dims": [64, 128, 256],
    "diffusion_step_embed_dim": 64,
    "spatial_softmax_num_keypoints": 32,
    "use_group_norm": True,
    # CPU budget: one ResNet-18 shared by the cameras, on 48x48 resizes of the 64x64 frames.
    "use_separate_rgb_encoder_per_camera": False,
    "resize_shape": [48, 48],
    "pretrained_backbone_weights": None,
    "crop_ratio": 0.875,
    "noise_scheduler_type": "DDIM",
    "num_train_timesteps": 100,
    "num_inference_steps": 16,
    "beta_schedule": "squaredcos_cap_v2",
    "clip_sample": True,
}


def policy_cameras(visuo_tactile: bool) -> list[str]:
    """Vision-only base (the paper's main setting) or visuo-tactile base (App. G)."""
    return [FRONT, WRIST, GELSIGHT] if visuo_tactile else [FRONT, WRIST]


def input_features(image_size: int, visuo_tactile: bool) -> dict[str, dict]:
    feats = {
        cam: {"type": "VISUAL", "shape": [3, image_size, image_size]} for cam in policy_cameras(visuo_tactile)
    }
    feats[STATE] = {"type": "STATE", "shape": [8]}
    return feats


def _cli_value(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, list | tuple | dict):
        return json.dumps(value)
    return str(value)


def lerobot_train_policy_args(image_size: int, visuo_tactile: bool = False) -> list[str]:
    """``--policy.*`` arguments of ``lerobot-train --policy.type=diffusion`` for the sim base policy."""
    args = ["--policy.type=diffusion", "--policy.push_to_hub=false"]
    args += [f"--policy.{k}={_cli_value(v)}" for k, v in SIM_DIFFUSION_OVERRIDES.items()]
    args.append(f"--policy.input_features={json.dumps(input_features(image_size, visuo_tactile))}")
    return args


def make_sim_diffusion_config(image_size: int, visuo_tactile: bool = False, **overrides: Any):
    """The same architecture as a ``DiffusionConfig`` object."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    feats = {
        k: PolicyFeature(type=FeatureType[v["type"]], shape=tuple(v["shape"]))
        for k, v in input_features(image_size, visuo_tactile).items()
    }
    kwargs = {**SIM_DIFFUSION_OVERRIDES, **overrides}
    kwargs["down_dims"] = tuple(kwargs["down_dims"])
    kwargs["resize_shape"] = tuple(kwargs["resize_shape"]) if kwargs.get("resize_shape") else None
    return DiffusionConfig(
        input_features=feats,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))},
        push_to_hub=False,
        **kwargs,
    )


def save_untrained_policy(config, directory, action_range: float = 1.0):
    """Save a random-weight diffusion policy with processors, laid out as lerobot-train writes it.

    For benchmarks and tests that need the architecture but not a trained policy. Normalisation
    statistics are fixed: images mean 0.5 / std 0.25, state in [-1, 1], actions in [-action_range, action_range].
    """
    from pathlib import Path

    import torch
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
    from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors

    policy = DiffusionPolicy(config)
    stats = {
        k: {"mean": torch.full((3, 1, 1), 0.5), "std": torch.full((3, 1, 1), 0.25)}
        for k in config.image_features
    }
    state_dim = config.robot_state_feature.shape[0]
    action_dim = config.action_feature.shape[0]
    stats[STATE] = {"min": -torch.ones(state_dim), "max": torch.ones(state_dim)}
    stats["action"] = {
        "min": -action_range * torch.ones(action_dim),
        "max": action_range * torch.ones(action_dim),
    }
    pre, post = make_diffusion_pre_post_processors(config, dataset_stats=stats)
    directory = Path(directory)
    for obj in (policy, pre, post):
        obj.save_pretrained(directory)
    return directory
