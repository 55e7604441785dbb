"""The localisation probe: a linear map from the policy encoder's keypoints to the object's position."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_vital.experiment.base_policy import FRONT, WRIST, make_sim_diffusion_config
from lerobot_vital.experiment.diagnostics import image_features, probe_position


def test_probe_finds_a_linearly_encoded_position_and_not_a_random_one():
    rng = np.random.default_rng(0)
    positions = rng.uniform(-7.5, 7.5, (150, 2))
    encoded = positions @ rng.normal(size=(2, 16)) + 0.01 * rng.normal(size=(150, 16))
    found = probe_position(encoded, positions)
    assert found["train"] == 100 and found["test"] == 50
    assert found["median_error"] < 0.1 < 3.0 < found["mean_baseline_error"]
    blind = probe_position(rng.normal(size=(150, 16)), positions)
    assert blind["median_error"] > 0.8 * blind["mean_baseline_error"]
    with pytest.raises(ValueError, match="features has 150 rows, positions 149"):
        probe_position(encoded, positions[:-1])
    with pytest.raises(ValueError, match="train_fraction"):
        probe_position(encoded[:3], positions[:3])


def test_image_features_use_the_eval_crop_unless_told_otherwise():
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    torch.manual_seed(0)
    policy = DiffusionPolicy(make_sim_diffusion_config(32)).eval()
    batch = {cam: torch.rand(2, 3, 32, 32) for cam in (FRONT, WRIST)}
    with torch.no_grad():
        centre = image_features(policy, batch, FRONT)
        assert centre.shape == (2, 2 * policy.config.spatial_softmax_num_keypoints)
        assert torch.equal(centre, image_features(policy, batch, FRONT))
        assert not torch.equal(centre, image_features(policy, batch, WRIST))
        shifted = [image_features(policy, batch, FRONT, random_crop=True) for _ in range(4)]
    assert any(not torch.allclose(s, centre) for s in shifted)


def test_policy_directories_load_with_their_image_size(tmp_path):
    from lerobot_vital.experiment.base_policy import save_untrained_policy
    from lerobot_vital.experiment.diagnostics import load_policy_dir

    with pytest.raises(FileNotFoundError, match=f"--policy_path {tmp_path}: no config.json"):
        load_policy_dir(str(tmp_path))
    save_untrained_policy(make_sim_diffusion_config(32), tmp_path / "policy")
    policy, pre, post, size = load_policy_dir(str(tmp_path / "policy"))
    assert size == 32 and policy.config.type == "diffusion" and callable(pre) and callable(post)
