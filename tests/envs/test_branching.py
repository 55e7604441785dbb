"""Counterfactual branches: a seeded replay rebuilds the episode's state, and branches measure real contact."""

from __future__ import annotations

import numpy as np
import pytest

from lerobot_vital.envs.branching import TARGET_CONTACT_STATE, replay, run_branch
from lerobot_vital.envs.experts import ScriptedExpert
from lerobot_vital.envs.vital_sim_env import VitalSimEnv

SIZE = 16


def expert_actions(env: VitalSimEnv, seed: int, goal: str) -> tuple[list[np.ndarray], list[dict], list[dict]]:
    obs, info = env.reset(seed=seed, options={"goal": goal})
    expert = ScriptedExpert(env, "good", seed=seed)
    expert.reset()
    actions, infos, observations = [], [info], [obs]
    for _ in range(env._max_episode_steps):
        actions.append(np.asarray(expert.act(obs), np.float32))
        obs, _, terminated, truncated, info = env.step(actions[-1])
        infos.append(info)
        observations.append(obs)
        if terminated or truncated:
            break
    return actions, infos, observations


@pytest.fixture(scope="module")
def wipe_episode():
    env = VitalSimEnv("wipe", image_size=SIZE)
    actions, infos, observations = expert_actions(env, seed=3, goal="black")
    yield env, actions, infos, observations
    env.close()


def test_a_branch_of_the_executed_actions_reproduces_the_episode(wipe_episode):
    _, actions, infos, observations = wipe_episode
    other = VitalSimEnv("wipe", image_size=SIZE)
    k = 40
    branch = run_branch(other, 3, "black", actions[:k], actions[k : k + 8])
    assert branch.start_progress == infos[k]["progress"]
    assert [i["progress"] for i in branch.infos] == [i["progress"] for i in infos[k + 1 : k + 9]]
    assert [i["contact_state"] for i in branch.infos] == [i["contact_state"] for i in infos[k + 1 : k + 9]]
    for got, want in zip(branch.observations, observations[k + 1 : k + 9], strict=True):
        np.testing.assert_array_equal(got["pixels"]["gelsight"], want["pixels"]["gelsight"])
        np.testing.assert_array_equal(got["agent_pos"], want["agent_pos"])
    other.close()


def test_pressing_harder_from_the_same_state_raises_the_real_force(wipe_episode):
    env, actions, infos, _ = wipe_episode
    firm = next(
        i for i, info in enumerate(infos) if info["contact_state"] == 2 and i > 0
    )  # ContactState.FIRM
    press, lift = np.zeros((8, 7), np.float32), np.zeros((8, 7), np.float32)
    press[:, 2], lift[:, 2] = -1.0, 1.0
    press[:, 6] = lift[:, 6] = 1.0  # keep the eraser
    pressed = run_branch(env, 3, "black", actions[:firm], press).summary(TARGET_CONTACT_STATE["wipe"])
    lifted = run_branch(env, 3, "black", actions[:firm], lift).summary(TARGET_CONTACT_STATE["wipe"])
    assert pressed["force"] > lifted["force"] + 1.0
    assert pressed["target_frac"] >= lifted["target_frac"] and lifted["d_progress"] <= pressed["d_progress"]
    assert pressed["held"] == 1.0 and 0.0 <= lifted["target_frac"] <= 1.0


def test_replay_refuses_a_prefix_past_the_episode_end():
    env = VitalSimEnv("wipe", image_size=SIZE, episode_length=5)
    with pytest.raises(ValueError, match="ended at step 5 of a 7-step prefix"):
        replay(env, 0, "orange", [np.zeros(7, np.float32)] * 7)
    env.close()
