import argparse
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from lerobot_vital import VitalSteeredConfig
from lerobot_vital.experiment.diagnostics import (
    add_common_arguments,
    add_policy_and_expert_arguments,
    append_episodes,
    closest_held_offsets,
    component_overrides,
    episode_steering,
    erasing_stall,
    load_seed_runs,
    parse_policy_and_expert_arguments,
    summarise_oracle,
    summarise_stalls,
    write_policy_results,
)
from lerobot_vital.steering.interfaces import STATE_KEY


def test_benchmark_flags_override_the_steered_policys_options(tmp_path):
    parser = argparse.ArgumentParser()
    add_common_arguments(parser, str(tmp_path / "out.json"), episodes=2)
    flags = [
        f"--world_model={tmp_path}/wm",
        "--verifier_camera=observation.images.wrist",
        "--lookahead_noise=shared",
        "--lookahead_actions=planned",
        "--lookahead_draws=3",
        "--sampling_eta=0.0",
        "--execute_steps=4",
        "--noise_scale=1.5",
    ]
    overrides = component_overrides(parser.parse_args(flags))
    assert overrides["world_model_path"] == str((tmp_path / "wm").resolve())
    config = VitalSteeredConfig(**overrides)
    assert (config.verifier_camera, config.lookahead_noise) == ("observation.images.wrist", "shared")
    assert (config.lookahead_actions, config.lookahead_draws) == ("planned", 3)
    assert overrides["sampling_eta"] == 0.0  # given, so passed on, though it is falsy
    assert (config.execute_steps, config.noise_scale) == (4, 1.5)
    assert component_overrides(parser.parse_args([])) == {}


def test_policy_rows_take_their_names_and_modes_and_bad_ones_are_refused(tmp_path, monkeypatch):
    def parse(*flags):
        parser = argparse.ArgumentParser()
        add_policy_and_expert_arguments(parser, str(tmp_path / "out.json"))
        monkeypatch.setattr("sys.argv", ["bench", *flags])
        return parse_policy_and_expert_arguments(parser, "wipe")

    args = parse("--policy_path", "a", "b/c", "--policy_name", "base", "vital")
    assert args.policy_runs == [("base", "a", None), ("vital", "b/c", None)] and args.task == "wipe"
    assert parse("--policy_path", "a").policy_runs == [("a", "a", None)]
    args = parse("--policy_path", "a", "b", "--policy_mode", "saved", "visual_lookahead")
    assert args.policy_runs == [("a", "a", None), ("b", "b", {"mode": "visual_lookahead"})]
    written = write_policy_results(args, 2, 1.0, {})  # the JSON says what each row ran
    assert json.loads((tmp_path / "out.json").read_text()) == written
    assert written["policy_dirs"]["b"] == {"path": "b", "overrides": {"mode": "visual_lookahead"}}
    with pytest.raises(SystemExit):
        parse("--policy_path", "a", "--policy_mode", "lookahead")  # not a steering mode
    with pytest.raises(SystemExit):
        parse("--policy_path", "a", "b", "--policy_name", "base")
    with pytest.raises(SystemExit):
        parse("--policy_name", "base")  # neither a policy nor an expert


class _WindowedWorldModel(torch.nn.Module):
    """Keeps what ``encode`` was given: a world model whose tactile encoder reads a window of frames."""

    camera_keys = ("observation.images.front",)
    tactile_key = "observation.images.gelsight"

    def __init__(self, window: int) -> None:
        super().__init__()
        self.config = SimpleNamespace(tactile_window=window)
        self.weight = torch.nn.Parameter(torch.zeros(1))
        self.seen: dict = {}

    def encode(self, observation):
        self.seen = observation
        return {k: v.flatten(1).float().mean(1, keepdim=True) for k, v in observation.items()}


def _observation(t: int) -> dict:
    pixels = {k: np.full((8, 8, 3), 10 * t, np.uint8) for k in ("front", "wrist", "gelsight")}
    return {"pixels": pixels, "agent_pos": np.full(8, t, np.float32)}


def test_real_latents_encode_the_last_observation_with_a_tactile_window():
    from lerobot_vital.experiment.diagnostics import real_latents

    wm = _WindowedWorldModel(window=3)
    real_latents(wm, [_observation(t) for t in range(5)], "wipe")
    assert sorted(wm.seen) == sorted([STATE_KEY, *wm.camera_keys, wm.tactile_key])  # the wrist is not read
    assert wm.seen[STATE_KEY].tolist() == [[4.0] * 8]
    assert wm.seen["observation.images.front"].shape == (1, 3, 8, 8)
    window = wm.seen[wm.tactile_key]  # (1, 3, 3, H, W), oldest first
    assert window.shape == (1, 3, 3, 8, 8)
    np.testing.assert_allclose(window[0, :, 0, 0, 0] * 255, [20, 30, 40], atol=1e-3)
    # fewer observations than the window: the oldest is repeated
    real_latents(wm, [_observation(6), _observation(7)], "wipe")
    np.testing.assert_allclose(wm.seen[wm.tactile_key][0, :, 0, 0, 0] * 255, [60, 60, 70], atol=1e-3)
    # a single-frame tactile encoder gets the frame itself
    single = _WindowedWorldModel(window=1)
    real_latents(single, [_observation(1)], "wipe")
    assert single.seen[single.tactile_key].shape == (1, 3, 8, 8)


def test_saved_runs_merge_in_seed_order_with_their_steps_renumbered(tmp_path):
    def run(name, first, episodes):
        steps = [{"episode": e, "seed": first + e} for e in range(episodes) for _ in range(2)]
        path = tmp_path / name
        path.write_text(
            json.dumps(
                {
                    "seeds": [first, first + episodes - 1],
                    "episodes": list(range(first, first + episodes)),
                    "steps": steps,
                }
            )
        )
        return str(path)

    later, earlier = run("b.json", 210, 2), run("a.json", 200, 3)
    merged = {"episodes": [], "steps": []}
    for saved in load_seed_runs([later, earlier]):
        append_episodes(merged, saved["episodes"], saved["steps"])
    assert merged["episodes"] == [200, 201, 202, 210, 211]
    # each step still points at its own episode, now by its place in the merged list
    assert all(merged["episodes"][r["episode"]] == r["seed"] for r in merged["steps"])
    assert [r["episode"] for r in merged["steps"]] == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]

    with pytest.raises(ValueError, match="overlap"):
        load_seed_runs([earlier, run("c.json", 202, 2)])
    (tmp_path / "bad.json").write_text(json.dumps({"episodes": []}))
    with pytest.raises(ValueError, match="bad.json"):
        load_seed_runs([str(tmp_path / "bad.json")])


def test_the_oracle_summary_reports_how_close_a_held_candidate_came_to_the_commanded_hole():
    def outcomes(*candidates):  # (goal_offset m, still held) per candidate, progress rising with the hold
        return [
            {"progress": 0.1 * i, "real_score": 0.0, "held": float(held), "visual_ok": 1.0}
            | {"erased": float("nan"), "goal_offset": offset}
            for i, (offset, held) in enumerate(candidates)
        ]

    records = [
        # episode 0: the candidate that came within 0.5 mm had let go of the peg: it does not count
        {"episode": 0, "step": 0, "imagined_choice": 0, "choice": 1}
        | {"outcomes": outcomes((0.02, True), (0.0005, False))},
        {"episode": 0, "step": 8, "imagined_choice": 1, "choice": 1}
        | {"outcomes": outcomes((0.03, True), (0.004, True))},
        {"episode": 1, "step": 0, "imagined_choice": 0, "choice": 1}
        | {"outcomes": outcomes((0.05, True), (0.001, True))},
        {"episode": 2, "step": 0, "imagined_choice": 0, "choice": 0}  # never held
        | {"outcomes": outcomes((0.001, False), (0.002, False))},
    ]
    assert closest_held_offsets(records) == [0.004, 0.001, np.inf]
    episodes = [
        {"is_success": False, "visual_success": True, "contact_success": False}
        | {"progress": 0.5, "erased": float("nan"), "steps": 150}
    ] * 3
    summary = summarise_oracle(episodes, records)
    # the median episode's closest; one episode in three had a held candidate within the 1.5 mm tolerance
    assert summary["closest_held_offset"] == 0.004
    assert summary["aligned_candidate"] == pytest.approx(100 / 3)
    # the other tasks' outcomes (and runs recorded before the offset) carry none: nothing is reported
    for r in records:
        for o in r["outcomes"]:
            o["goal_offset"] = float("nan")
    assert closest_held_offsets(records) == [] and "closest_held_offset" not in summarise_oracle(
        episodes, records
    )


def test_erasing_stall_finds_the_last_gain_and_reads_the_steering_after_it():
    def steer(step, scores, tactile):
        return {
            "step": step,
            "visual_reward": max(scores),
            "visual_scores": scores,
            "edit_rewards": [0.0, tactile],
        }

    trace = [
        steer(0, [0.1, 0.3], 0.2),
        steer(8, [0.2, 0.4], 0.3),
        steer(16, [0.8, 0.9], -0.2),
        steer(24, [0.7, 0.7], -0.4),
    ]
    trace += [steer(0, [0.5, 0.6], 0.1)]  # the next episode
    first, second = episode_steering(trace)
    assert [r["step"] for r in first] == [0, 8, 16, 24] and len(second) == 1
    episode = {"seed": 7, "steps": 40, "is_success": False, "erased": 0.5, "progress": 0.6, "trace_every": 10}
    row = erasing_stall({**episode, "erased_trace": [0.5, 0.5, 0.5, 0.5]}, first)  # all by step 10
    assert row["stall_step"] == 10 and row["steps_after_stall"] == 30 and row["steering_steps_after"] == 2
    assert row["chosen_score"] == pytest.approx(0.8) and row["score_spread"] == pytest.approx(0.05)
    assert row["tactile_reward"] == pytest.approx(-0.3)  # the edited chunk's: lifted
    never = erasing_stall({**episode, "erased_trace": [0.0] * 4}, first)
    assert never["stall_step"] == 0 and never["steering_steps_after"] == 4
    done = erasing_stall({**episode, "steps": 35, "erased_trace": [0.0, 0.2, 0.6, 1.0]}, first)
    assert done["stall_step"] == 35 and done["steering_steps_after"] == 0 and done["chosen_score"] is None
    summary = summarise_stalls([row, never, {**done, "is_success": True, "no_contact_steps": 9}])
    assert summary["failed_grasped"] == 0  # rows without grasped steps are left out of the failures
    row["grasped_steps"] = never["grasped_steps"] = 30
    summary = summarise_stalls([row, never, {**done, "is_success": True, "no_contact_steps": 9}])
    assert summary["failed_grasped"] == 2 and summary["median_stall_step"] == 5
    assert summary["lifted_after_stall"] == 2 and summary["on_board_after_stall"] == 0  # -0.3, -0.025
    assert summary["mean_erased"] == pytest.approx(0.5) and summary["median_no_contact_steps_completed"] == 9
