import os
import sys
from pathlib import Path

import pytest
import torch

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).parent))
torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_policy_dir(tmp_path_factory) -> Path:
    from toys import make_tiny_diffusion_policy

    return make_tiny_diffusion_policy(tmp_path_factory.mktemp("tiny_diffusion"))


@pytest.fixture(scope="session")
def tiny_policy_dir_2obs(tmp_path_factory) -> Path:
    from toys import make_tiny_diffusion_policy

    return make_tiny_diffusion_policy(tmp_path_factory.mktemp("tiny_diffusion_2obs"), n_obs_steps=2)
