"""The reach diagnostic: closest approach to the object before the grasp, and the localisation check."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lerobot_vital.envs.vital_sim_env import VitalSimEnv
from lerobot_vital.experiment.diagnostics import (
    ExpertPolicy,
    alignment_episode,
    expert_runs,
    hold_episode,
    reach_episode,
    summarise_alignment,
    summarise_hold,
    summarise_reach,
)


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


def test_alignment_separates_the_good_expert_from_the_misaligned_one():
    env = VitalSimEnv("insertion", image_size=16)
    runs = {
        q: [
            alignment_episode(env, ExpertPolicy(env, q, seed=s), identity, identity, s, "right")
            for s in (1, 2)
        ]
        for q in ("good", "misaligned")
    }
    still = alignment_episode(env, StillPolicy(), identity, identity, 1, "right")
    noisy = [
        alignment_episode(
            env, ExpertPolicy(env, "good", seed=1, action_noise=0.3), identity, identity, 1, "right"
        )
        for _ in range(2)
    ]
    loose = alignment_episode(
        env, ExpertPolicy(env, "good", seed=1, grip=0.5), identity, identity, 1, "right"
    )
    env.close()
    for e in runs["good"]:
        assert e["attempt_at_goal_hole"] and e["attempt_offset_mm"] < 0.5 and e["inserted"]
        assert (
            e["grasp_step"] < e["attempt_step"] and e["jammed_steps"] == 0 and e["closest_to_goal_cm"] < 0.1
        )
    for e in runs["misaligned"]:
        assert e["attempt_at_goal_hole"] and 2.4 < e["attempt_offset_mm"] < 4.2 and not e["inserted"]
        assert e["jammed_steps"] > 0 and e["best_hover_offset_mm"] > 2.0
    assert loose["grasp_step"] is None and not loose["inserted"]  # the fingers never reach the peg
    assert noisy[0] == noisy[1] and noisy[0]["attempt_offset_mm"] != runs["good"][0]["attempt_offset_mm"]
    assert (
        still["grasp_step"] is None and still["attempt_step"] is None and still["attempt_offset_mm"] is None
    )

    good, bad = summarise_alignment(runs["good"] + [still]), summarise_alignment(runs["misaligned"])
    assert good["grasped_pct"] == pytest.approx(200 / 3) and good["inserted_pct"] == pytest.approx(200 / 3)
    assert good["attempts_within_clearance_pct"] == 100 and bad["attempts_within_align_tolerance_pct"] == 0
    assert bad["median_attempt_offset_mm"] > good["median_attempt_offset_mm"]

    with pytest.raises(ValueError, match="'wipe'"):
        alignment_episode(VitalSimEnv("wipe", image_size=16), StillPolicy(), identity, identity, 1, "orange")


class LetGoPolicy(ExpertPolicy):
    """The scripted expert, until the dropper's bulb is ``height`` above where it started: then it opens."""

    def __init__(self, env, height: float, **kwargs):
        super().__init__(env, **kwargs)
        self.task, self.height, self.start = env.unwrapped.task_logic, height, None

    def select_action(self, batch):
        action = super().select_action(batch)
        z = float(self.task.object_pos()[2])
        self.start = z if self.start is None else self.start
        if z > self.start + self.height:
            action[0, 6] = -1.0
        return action


def test_hold_finds_the_drops_and_the_commands_that_caused_them():
    env = VitalSimEnv("pipette", image_size=16)
    good = [hold_episode(env, ExpertPolicy(env, seed=s), identity, identity, s, "yellow") for s in (1, 2)]
    shaky = hold_episode(env, ExpertPolicy(env, seed=1, grip_noise=0.1), identity, identity, 1, "yellow")
    let_go = hold_episode(env, LetGoPolicy(env, 0.04, seed=1), identity, identity, 1, "yellow")
    env.close()
    for e in good:
        assert e["grasp_step"] is not None and e["lifted_steps"] > 100 and not e["drops"]
        assert e["first_cup"] == "yellow" and e["visual_success"]
        held = np.array(e["held_commands"])
        assert len(held) == e["lifted_steps"] and (held > e["contact_command"]).all()
    assert e["contact_command"] < e["release_command"]
    assert shaky["drops"] and min(d["command"] for d in shaky["drops"]) < shaky["contact_command"]
    assert len(let_go["drops"]) == 1 and let_go["drops"][0]["command"] == -1.0
    drop = let_go["drops"][0]
    assert drop["to_red_cup_cm"] < 1.0 and drop["remaining"] == pytest.approx(1.0, abs=0.5)
    assert let_go["first_cup"] is None

    summary = summarise_hold([*good, let_go])
    assert summary["grasped_pct"] == 100 and summary["dropped_pct"] == pytest.approx(100 / 3)
    assert summary["drops"] == 1 and summary["drops_at_or_after_command_below_contact_pct"] == 100
    assert summary["drops_within_5cm_of_red_cup_pct"] == 100 and summary["median_drop_command"] == -1.0
    assert summary["reached_a_cup_pct"] == pytest.approx(200 / 3)
    assert summarise_hold(good)["median_drop_command"] is None
    # the expert's grip is piecewise constant; noise on every command makes it jump from step to step
    steady, jittery = summarise_hold(good), summarise_hold([shaky])
    assert steady["held_command_change_median"] == 0.0 and steady["held_command_jumps_pct"] < 5
    assert jittery["held_command_change_median"] > 0.02 and jittery["held_command_jumps_pct"] > 15
    assert all(len(e["held_command_changes"]) == e["lifted_steps"] - 1 for e in good)

    with pytest.raises(ValueError, match="'wipe'"):
        hold_episode(VitalSimEnv("wipe", image_size=16), StillPolicy(), identity, identity, 1, "orange")


def test_expert_runs_name_every_combination_of_their_settings():
    runs = expert_runs(["good", "misaligned"], action_noise=[0.0, 0.1], grip=[None, 0.5])
    assert len(runs) == 8 and all(path is None for _, path, _ in runs)
    names = {name: kwargs for name, _, kwargs in runs}
    assert names["expert:good"] == {"quality": "good", "action_noise": 0.0, "grip": None}
    assert names["expert:misaligned+action_noise0.1+grip0.5"]["grip"] == 0.5
