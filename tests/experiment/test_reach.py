"""The reach diagnostic: closest approach to the object before the grasp, and the localisation check."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot_vital.envs.vital_sim_env import VitalSimEnv
from lerobot_vital.experiment.diagnostics import (
    ExpertPolicy,
    alignment_episode,
    coverage_episode,
    expert_runs,
    hold_episode,
    reach_episode,
    summarise_alignment,
    summarise_coverage,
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


def test_coverage_sees_the_partial_wipe_leave_unswept_marks_and_the_good_one_follow_them():
    env = VitalSimEnv("wipe", image_size=16)
    seeds = (1, 2, 3, 4)
    runs = {
        q: [
            coverage_episode(env, ExpertPolicy(env, q, seed=s), identity, identity, s, "orange")
            for s in seeds
        ]
        for q in ("good", "partial")
    }
    still = coverage_episode(env, StillPolicy(), identity, identity, 1, "orange")
    # the marks' centre as drawn, in the side's frame (y away from the board's middle), within their region
    task = env.unwrapped.task_logic
    env.reset(seed=4, options={"goal": "orange"})
    black, orange = task.marks_centroid(0), task.marks_centroid(1)
    env.close()
    assert task.REGION_X[0] < black[0] < task.REGION_X[1] and task.REGION_Y[0] < black[1] < task.REGION_Y[1]
    assert task.REGION_Y[0] < -orange[1] < task.REGION_Y[1]
    assert np.allclose(runs["good"][-1]["ink_centroid_cm"], [100 * orange[0], -100 * orange[1]])
    for e in runs["good"]:
        assert e["side"] == "orange" and e["visual_success"]
        # erasing happens only under the pressed eraser, the step that completes the wipe included
        assert e["ink_swept_pct"] >= e["erased_pct"] - 1e-3 and e["erased_pct"] > 90
        assert e["x_extent_missed_cm"] < 1.0
    for e in runs["partial"]:
        # it stops after half of its rows: what is left was never pressed over, and it stays lifted
        assert e["erased_pct"] < 90 and e["left_unswept_pct"] > 90 and e["x_extent_missed_cm"] > 1.0
        assert e["off_board_after_last_press"] > 20
    assert still["side"] is None and still["swept_centroid_cm"] is None and not still["is_success"]

    good, partial = summarise_coverage(runs["good"] + [still]), summarise_coverage(runs["partial"])
    assert good["episodes"] == 5 and good["pressed_pct"] == 80 and good["success_pct"] == 80
    assert good["mean_ink_swept_pct"] > partial["mean_ink_swept_pct"] + 20
    assert good["median_off_board_after_last_press"] < partial["median_off_board_after_last_press"]
    # the expert plans its rows from the marks: the pressed area follows them from seed to seed
    assert good["centroid_y_rank_correlation"] > 0.7

    with pytest.raises(ValueError, match="'insertion'"):
        coverage_episode(
            VitalSimEnv("insertion", image_size=16), StillPolicy(), identity, identity, 1, "left"
        )


class SteeredPartialWiper(ExpertPolicy):
    """The partial-wipe expert reporting a steering step every 8 actions with two candidates, one that goes
    straight down and one that goes up; it always picks the one going up."""

    def __init__(self, env, **kwargs):
        super().__init__(env, "partial", **kwargs)
        self.last_steering, self._step = None, 0
        self.sampler = SimpleNamespace(executed=lambda horizon: horizon[:, :8])  # a sampler's executed part

    def reset(self):
        super().reset()
        self._step = 0

    def select_action(self, batch):
        if self._step % 8 == 0:
            candidates = torch.zeros(2, 16, 7)
            candidates[0, :, 2], candidates[1, :, 2] = -1.0, 1.0
            result = SimpleNamespace(actions=candidates[:1, :8], candidates=candidates, chosen=[1])
            self.last_steering = {"result": result}
        self._step += 1
        return super().select_action(batch)


def test_coverage_asks_whether_the_candidates_would_bring_a_lifted_eraser_back_down():
    env = VitalSimEnv("wipe", image_size=16)
    steered = coverage_episode(env, SteeredPartialWiper(env, seed=2), identity, identity, 2, "orange")
    plain = coverage_episode(env, ExpertPolicy(env, "partial", seed=2), identity, identity, 2, "orange")
    env.close()
    # it lifts after half of its rows; from then on one candidate in two goes down, and never the chosen one
    assert steered["hover_steering_steps"] > 5
    assert steered["hover_candidates_reaching_pct"] == 50.0 and steered["hover_chosen_reaching_pct"] == 0.0
    assert plain["hover_steering_steps"] == 0 and plain["hover_candidates_reaching_pct"] is None
    summary = summarise_coverage([steered, plain])
    assert summary["hovered_pct"] == 50 and summary["mean_hover_candidates_reaching_pct"] == 50.0
    assert summary["hover_steps"] == steered["hover_steering_steps"] == len(steered["hover"])
    assert summary["hover_steps_offering_a_return_pct"] == 100
    assert summary["return_chosen_when_offered_pct"] == 0


def test_expert_runs_name_every_combination_of_their_settings():
    runs = expert_runs(["good", "misaligned"], action_noise=[0.0, 0.1], grip=[None, 0.5])
    assert len(runs) == 8 and all(path is None for _, path, _ in runs)
    names = {name: kwargs for name, _, kwargs in runs}
    assert names["expert:good"] == {"quality": "good", "action_noise": 0.0, "grip": None}
    assert names["expert:misaligned+action_noise0.1+grip0.5"]["grip"] == 0.5


class FrameIndexVerifier:
    """Scores the k-th frame it is given 1.0 from frame ``first`` on, 0.0 before (``first=None``: never)."""

    def __init__(self, first: int | None):
        self.first = first

    def score(self, frames, text):
        assert frames.ndim == 4 and "yellow cup" in text  # the first phase's objective for the yellow goal
        return torch.tensor([float(self.first is not None and k >= self.first) for k in range(len(frames))])


class TracedExpert(ExpertPolicy):
    """An expert with a steered policy's trace: phase 0, visual reward 1.0 from step ``first`` on."""

    def __init__(self, env, first: int, **kw):
        super().__init__(env, **kw)
        self.first, self.trace, self._step = first, [{"step": -8, "phase": 0, "visual_reward": 1.0}], 0

    def reset(self):
        super().reset()
        self._step = 0

    def select_action(self, batch):
        if self._step % 8 == 0:
            self.trace.append(
                {"step": self._step, "phase": 0, "visual_reward": float(self._step >= self.first)}
            )
        self._step += 1
        return super().select_action(batch)


def test_phase_switch_finds_where_the_first_phase_passes_and_what_was_in_hand():
    from lerobot_vital.experiment.diagnostics import phase_switch_episode, summarise_phase_switch
    from lerobot_vital.steering.phases import load_phase_plans

    plans = load_phase_plans("configs/phase_plans/pipette.yaml")
    verifiers = {
        "always": FrameIndexVerifier(0),
        "late": FrameIndexVerifier(12),
        "never": FrameIndexVerifier(None),
    }
    env = VitalSimEnv("pipette", image_size=16)

    def run(policy):
        return phase_switch_episode(
            env, policy, identity, identity, 1, "yellow", verifiers=verifiers, plans=plans
        )

    good = run(TracedExpert(env, first=96, seed=1))
    empty = run(ExpertPolicy(env, seed=1, grip=-1.0))  # the same moves, the gripper never closing
    env.close()
    assert good["lifted_steps"] > 100 and good["first_cup"] == "yellow" and good["closest_to_goal_cup_cm"] < 5
    assert empty["lifted_steps"] == 0 and empty["first_cup"] is None
    for e in (good, empty):
        always, late, never = (e["scores"][k] for k in ("always", "late", "never"))
        assert always["pass_step"] == 0 and not always["lifted_at_pass"]  # nothing is lifted at the start
        assert always["to_goal_cup_cm_at_pass"] > 10
        assert late["pass_step"] == 96 and never["pass_step"] is None and never["lifted_at_pass"] is None
    assert good["scores"]["late"]["lifted_at_pass"] and not empty["scores"]["late"]["lifted_at_pass"]
    # the trace's records of an earlier episode (step -8) are not this episode's
    assert good["scores"]["policy"]["pass_step"] == 96 and good["scores"]["policy"]["lifted_at_pass"]
    assert "policy" not in empty["scores"]

    verifier_scores = [{**e, "scores": {k: e["scores"][k] for k in verifiers}} for e in (good, empty)]
    summary = summarise_phase_switch(verifier_scores, 5.5)
    assert summary["lifted_pct"] == 50 and summary["reached_goal_cup_pct"] == 50
    assert summary["always"]["passed_pct"] == 100 and summary["always"]["passed_not_lifted_pct"] == 100
    assert summary["late"]["passed_pct"] == 100 and summary["late"]["passed_not_lifted_pct"] == 50
    assert summary["never"]["passed_pct"] == 0 and summary["never"]["median_pass_step"] is None
    with pytest.raises(ValueError, match="'wipe'"):
        phase_switch_episode(
            VitalSimEnv("wipe", image_size=16), StillPolicy(), identity, identity, 1, "orange", {}, plans
        )
