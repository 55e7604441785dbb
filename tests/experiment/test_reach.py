"""The reach diagnostic: closest approach to the object before the grasp, and the localisation check."""

from __future__ import annotations

import numpy as np
import torch

from lerobot_vital.envs.experts import ScriptedExpert
from lerobot_vital.envs.vital_sim_env import VitalSimEnv
from lerobot_vital.experiment.diagnostics import reach_episode, summarise_reach


class ExpertPolicy:
    """The scripted good expert behind the LeRobot policy calls the diagnostic makes."""

    def __init__(self, env):
        self.env = env

    def reset(self):
        self.expert = ScriptedExpert(self.env, "good", seed=0)
        self.expert.reset()

    def select_action(self, batch):
        return torch.from_numpy(np.asarray(self.expert.act(), np.float32))[None]


class StillPolicy:
    """Never moves: it stays where the object usually is (the centre of the start region)."""

    def reset(self):
        pass

    def select_action(self, batch):
        return torch.zeros(1, 7)


def identity(x):
    return x


def test_the_expert_grasps_and_a_policy_that_stays_put_does_not():
    env = VitalSimEnv("insertion", image_size=16)
    expert = reach_episode(env, ExpertPolicy(env), identity, identity, seed=5, goal="left", max_steps=80)
    assert expert["grasped"] and 0 < expert["grasp_step"] < 80
    assert expert["closest_xy_cm"] < 1.0 and expert["closest_step"] <= expert["grasp_step"]
    env.reset(seed=5, options={"goal": "left"})
    assert np.allclose(expert["object_start_xy"], env.unwrapped.task_logic.object_pos()[:2])

    still = [
        reach_episode(env, StillPolicy(), identity, identity, seed=s, goal="left", max_steps=10)
        for s in range(6)
    ]
    env.close()
    assert not any(e["grasped"] for e in still) and all(e["grasp_step"] is None for e in still)
    assert all(e["closest_step"] < 10 for e in still)
    summary = summarise_reach(still)
    assert summary["grasped_pct"] == 0 and summary["median_grasp_step"] is None
    # staying put misses by more the further the object starts from the middle: not localised
    assert summary["rho_offset_closest"] > 0.7


class NoisyPolicy:
    """Random actions from torch's generator, like a diffusion policy's noise draws."""

    def reset(self):
        pass

    def select_action(self, batch):
        return torch.randn(1, 7).clamp(-1, 1)


def test_episodes_repeat_their_policy_noise_with_the_seed():
    env = VitalSimEnv("insertion", image_size=16)
    runs = [
        reach_episode(env, NoisyPolicy(), identity, identity, seed=s, goal="left", max_steps=12)
        for s in (3, 3, 4)
    ]
    env.close()
    assert runs[0]["closest_xy_cm"] == runs[1]["closest_xy_cm"]
    assert runs[0]["closest_xy_cm"] != runs[2]["closest_xy_cm"]
