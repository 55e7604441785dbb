"""benchmarks/candidate_room.py: which steering steps leave the selection no room, on recorded candidate sets."""

import json
from pathlib import Path

import numpy as np
import pytest
from toys import load_script


def _bench():
    return load_script("benchmarks/candidate_room.py")


def _record(directory: Path, episodes: dict[int, tuple[np.ndarray, bool, bool]], task: str = "wipe") -> Path:
    directory.mkdir()
    (directory / "record_config.json").write_text(json.dumps({"task": task}))
    lines = []
    for seed, (progress, success, visual) in episodes.items():
        np.savez(directory / f"seed_{seed}.npz", progress=progress, seed=np.full(len(progress), seed))
        lines.append(json.dumps({"seed": seed, "is_success": success, "visual_success": visual}))
    (directory / "episodes.jsonl").write_text("\n".join(lines) + "\n")
    return directory


def test_episode_room_counts_the_stalled_erasing_steps_and_the_final_run():
    bench = _bench()
    progress = np.array(
        [
            [0.10, 0.20, 0.15],  # before the marks: not the stage
            [0.40, 0.55, 0.45],  # erasing, the candidates differ
            [0.60, 0.60, 0.601],  # erasing, none above the least
            [0.70, 0.80, 0.75],
            [0.90, 0.90, 0.90],  # the last two: no room
            [0.90, 0.902, 0.90],
        ]
    )
    room = bench.episode_room(progress, hold=0.31, tolerance=0.005)
    assert room["stage_steps"] == 5
    assert room["no_room_steps"] == 3
    assert room["final_no_room_run"] == 2
    assert room["spreads"] == pytest.approx([0.15, 0.001, 0.10, 0.0, 0.002])
    with pytest.raises(ValueError, match="steps, candidates"):
        bench.episode_room(np.zeros(4), 0.31, 0.005)


def test_episode_room_measures_how_far_apart_the_candidates_end_at_the_stage_steps():
    bench = _bench()
    progress = np.array([[0.1, 0.2, 0.3], [0.5, 0.6, 0.7]])  # only the second step is in the stage
    ends = np.zeros((2, 3, 3))
    ends[0, :, 0] = [0.0, 5.0, 9.0]  # before the stage: not counted
    ends[1, :, 0] = [0.0, 0.03, 0.0]
    ends[1, :, 1] = [0.0, 0.0, 0.04]  # distances 0.03, 0.04 and 0.05 between the three
    room = bench.episode_room(progress, hold=0.31, tolerance=0.005, end_positions=ends)
    assert room["end_distances"] == pytest.approx([0.04])
    assert bench.episode_room(progress, 0.31, 0.005)["end_distances"] == []
    with pytest.raises(ValueError, match="end_positions"):
        bench.episode_room(progress, 0.31, 0.005, end_positions=np.zeros((2, 4, 3)))


def test_group_room_pools_directories_and_counts_only_failures_on_the_goal_side(tmp_path):
    bench = _bench()
    stall = np.array([[0.5, 0.6], [0.7, 0.7], [0.7, 0.7]])
    done = np.array([[0.5, 0.9], [1.0, 1.0]])
    wrong_side = np.array([[0.3, 0.3], [0.3, 0.3]])
    a = _record(tmp_path / "a", {1: (stall, False, True), 2: (done, True, True)})
    b = _record(tmp_path / "b", {3: (wrong_side, False, False)})
    r = bench.group_room([a, b], tolerance=0.005, stage_margin=0.01)
    assert r["num_candidates"] == 2 and r["episodes"] == 3
    assert (r["completed"], r["visual"]) == (1, 2)
    assert r["stage_steps"] == 4  # 3 of the stalled episode, 1 of the completed one (progress 1 is done)
    assert r["no_room_steps"] == 2
    assert r["final_no_room_runs"] == [2]  # the wrong-side episode never reached the marks
    assert [e["seed"] for e in r["per_episode"]] == [1, 2, 3]


def test_pipette_stage_runs_from_the_tip_over_the_cup_to_the_transfer(tmp_path):
    """On the pipette the candidates' progress sits exactly at the hold progress over the commanded cup until
    one squeezes; the stage counts those steps, and ends once even the least has transferred (0.5)."""
    from lerobot_vital.experiment.diagnostics import goal_hold_progress

    bench = _bench()
    hold = goal_hold_progress("pipette")
    progress = np.array(
        [
            [0.20, 0.30, 0.36],  # carrying: not the stage
            [hold, hold, hold],  # over the cup, nobody squeezes: no room
            [hold, hold + 0.05, hold],  # one candidate puts liquid in
            [0.55, 0.60, 0.58],  # transferred, returning: not the stage
        ]
    )
    d = _record(tmp_path / "p", {5: (progress, False, True)}, task="pipette")
    outcome = {"seed": 5, "is_success": False, "visual_success": True, "contact_success": False}
    (d / "episodes.jsonl").write_text(json.dumps({**outcome, "transferred": 0.2, "spilled": 0.0}) + "\n")
    r = bench.group_room([d], tolerance=0.005)
    assert r["task"] == "pipette" and r["stage_margin"] == 0.0
    assert (r["contact"], r["liquid_in_a_cup"]) == (0, 1) and r["per_episode"][0]["transferred"] == 0.2
    assert (r["stage_steps"], r["no_room_steps"]) == (2, 1)
    assert r["median_spread"] == pytest.approx(0.025)
    wipe = bench.group_room([_record(tmp_path / "w", {5: (progress, False, True)})], tolerance=0.005)
    assert wipe["stage_margin"] == 0.01 and wipe["stage_steps"] == 3  # the last three: past 0.31, short of 1


def test_pipette_counts_the_stage_steps_that_start_with_the_bulb_held(tmp_path):
    """The finger width of each executed step's starting state and its touched gel tell a hold on the bulb
    from one that has lost it; the run of held steps is counted from the arrival over the cup."""
    from lerobot_vital.experiment.diagnostics import goal_hold_progress

    bench = _bench()
    hold = goal_hold_progress("pipette")
    progress = np.array([[0.2, 0.3], [hold, hold], [hold, hold], [hold, hold], [hold, hold + 0.1]])
    bulb = bench.HELD_WIDTH["pipette"]
    # open, held, squeezed, slipped, held
    widths = np.array([0.09, bulb - 0.0004, bulb - 0.0008, 0.016, bulb])
    gel = np.zeros((len(widths), 3, 4, 4), np.uint8)
    gel[1:4] = 40  # touched from the grasp until the bulb slips; the last step's fingers close on nothing
    held = bench.held_steps("pipette", widths, gel)
    assert held.tolist() == [False, True, True, False, False]
    room = bench.episode_room(progress, hold, 0.005, held=held)
    assert (room["stage_steps"], room["held_stage_steps"], room["held_from_arrival"]) == (4, 2, 2)
    assert bench.held_steps("wipe", widths, gel) is None
    with pytest.raises(ValueError, match="gel"):
        bench.held_steps("pipette", widths, gel[:3])
    with pytest.raises(ValueError, match="held"):
        bench.episode_room(progress, hold, 0.005, held=np.ones(3, bool))
    d = _record(tmp_path / "p", {5: (progress, False, True)}, task="pipette")
    with np.load(d / "seed_5.npz") as z:
        arrays = dict(z)
    state = np.zeros((len(progress), 8), np.float32)
    state[:, 7] = widths
    mid_state = np.zeros((len(progress), 2, 8), np.float32)
    mid_state[..., 7] = bulb
    mid_gel = np.zeros((len(progress), 2, 3, 4, 4), np.uint8)
    mid_gel[1] = 40  # after the arrival both candidates keep the bulb; where it slips one would have
    mid_gel[2, 0] = 40
    np.savez(
        d / "seed_5.npz",
        **arrays,
        **{
            bench.START_STATE: state,
            bench.START_GEL: gel,
            bench.MID_STATE: mid_state,
            bench.MID_GEL: mid_gel,
        },
    )
    r = bench.group_room([d], tolerance=0.005)
    assert (r["held_stage_steps"], r["held_from_arrival"]) == (2, [2])
    assert r["held_stage_share"] == pytest.approx(0.5)
    assert (r["hold_losses"], r["hold_losses_some_candidate_kept"]) == (1, 1)  # lost after step 2
    assert r["mean_kept_share_at_losses"] == pytest.approx(0.5)
    assert r["per_episode"][0]["kept_shares_at_losses"] == [0.5]
    # a verifier that scores the brightest frame best: on the real frames it picks the candidate that keeps
    # the bulb at the one step whose candidates split on it, on the imagined ones the other
    real = np.zeros((len(progress), 2, 3, 4, 4), np.uint8)
    real[:, 0] = 200
    with np.load(d / "seed_5.npz") as z:
        arrays = dict(z)
    np.savez(
        d / "seed_5.npz",
        **arrays,
        **{"frames.front": real, "imagined.front": real[:, ::-1], "text": np.array(["transfer"] * 5)},
    )

    def brightness(frames, text):
        return frames.reshape(len(frames), -1).mean(1)

    brightest = bench.frame_scorer(brightness, "front")
    v = bench.group_room([d], tolerance=0.005, verifier=brightest)["verifier_hold"]
    assert v == {"split_steps": 1, "keepers_share": 0.5, "real_pick_keeps": 1.0, "imagined_pick_keeps": 0.0}
    with pytest.raises(KeyError, match="frames.wrist"):
        bench.group_room([d], tolerance=0.005, verifier=bench.frame_scorer(brightness, "wrist"))
    # a verifier of the imagination alone (a latent head) reports that source only
    second = np.tile([[0.0, 1.0]], (len(progress), 1))
    v = bench.group_room([d], tolerance=0.005, verifier=lambda path, z: {"imagined": second})["verifier_hold"]
    assert v == {"split_steps": 1, "keepers_share": 0.5, "imagined_pick_keeps": 0.0}
    # the final GelSight frames: the real one shows which candidate still holds at the end of the
    # lookahead (at the step whose candidates split on it); an imagination that never lets go does not
    end_state = np.zeros((len(progress), 2, 8), np.float32)
    end_state[..., 7] = bulb
    end_gel = np.zeros((len(progress), 2, 3, 4, 4), np.uint8)
    end_gel[1:3, 0] = 40  # candidate 0 holds at the end of steps 1 and 2, candidate 1 only of step 1
    end_gel[1, 1] = 40
    with np.load(d / "seed_5.npz") as z:
        arrays = dict(z)
    np.savez(
        d / "seed_5.npz",
        **arrays,
        **{
            bench.END_STATE: end_state,
            bench.END_GEL: end_gel,
            "frames.observation.images.gelsight": end_gel,
            "imagined.observation.images.gelsight": np.full_like(end_gel, 40),
        },
    )
    t = bench.group_room([d], tolerance=0.005)["end_hold_touch"]
    assert t == {"candidates": 2, "held_share": 0.5, "real_auc": 1.0, "imagined_auc": 0.5}
    # the executed actions: the candidate that drops the bulb opened the gripper on the way
    actions = np.zeros((len(progress), 2, 16, 7), np.float32)
    actions[..., bench.GRIP] = 0.5
    actions[2, 1, 5, bench.GRIP] = 0.4
    with np.load(d / "seed_5.npz") as z:
        arrays = dict(z)
    np.savez(d / "seed_5.npz", **{**arrays, "actions": actions})
    assert bench.group_room([d], tolerance=0.005)["end_hold_touch"]["grip_command_auc"] == 1.0
    assert bench.separation_auc([0.1, 0.9, 0.5], [False, True, False]) == 1.0
    assert np.isnan(bench.separation_auc([0.1, 0.2], [True, True]))
    with pytest.raises(ValueError, match="held_after"):
        bench.episode_room(progress, hold, 0.005, held=held, held_after=np.ones((5, 3), bool))
    wipe = bench.group_room([_record(tmp_path / "w", {5: (progress, False, True)})], tolerance=0.005)
    assert "held_stage_steps" not in wipe


def test_group_room_names_what_is_missing(tmp_path):
    bench = _bench()
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match="episodes.jsonl"):
        bench.group_room([empty], 0.005, 0.01)
    a = _record(tmp_path / "a", {1: (np.array([[0.5, 0.6]]), False, True)})
    (a / "episodes.jsonl").write_text(json.dumps({"seed": 9, "is_success": False, "visual_success": True}))
    with pytest.raises(KeyError, match="seed 1 has no line"):
        bench.group_room([a], 0.005, 0.01)


def test_rows_pair_episode_by_episode_on_their_seeds(tmp_path):
    from lerobot_vital.experiment.report import paired_differences

    bench = _bench()
    one = np.array([[0.5, 0.6]])
    a = _record(tmp_path / "a", {1: (one, False, True), 2: (one, True, True)})
    b = _record(tmp_path / "b", {1: (one, True, True), 2: (one, True, False)})
    ra, rb = (bench.group_room([d], 0.005, 0.01) for d in (a, b))
    d = paired_differences(bench.by_seed(ra), bench.by_seed(rb))
    assert d["n"] == 2
    assert d["is_success"]["diff"] == pytest.approx(50.0)
    assert d["visual_success"]["diff"] == pytest.approx(-50.0)
