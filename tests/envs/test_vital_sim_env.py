"""Behaviour of the simulated visuo-tactile benchmark: spaces, determinism, experts, success labels, touch."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

from lerobot_vital.envs import GOALS, INSTRUCTIONS, TASKS, ContactState, VitalSimEnvConfig, gym_id
from lerobot_vital.envs.experts import ScriptedExpert, expert_episode, grip_command, validate_quality_mix
from lerobot_vital.envs.tactile import GEOM_CYLINDER, GelSightRenderer
from lerobot_vital.envs.tasks import InsertionTask
from lerobot_vital.envs.vital_sim_env import VitalSimEnv

SMALL = 16  # image side for tests that only need the physics and labels


def run_expert(env: VitalSimEnv, quality: str, seed: int, goal: str | None = None) -> dict:
    """Final info of one expert episode, plus the per-step `contact_states` list."""
    infos = [info for _, info in expert_episode(env, quality, seed, goal)]
    return infos[-1] | {"contact_states": [info["contact_state"] for info in infos]}


@pytest.fixture(scope="module")
def envs():
    made = {task: VitalSimEnv(task, image_size=SMALL) for task in TASKS}
    yield made
    for env in made.values():
        env.close()


def test_import_is_cheap_and_registers():
    code = (
        "import sys, gymnasium as gym, lerobot_vital.envs as E;"
        "from lerobot.envs.configs import EnvConfig;"
        "assert 'mujoco' not in sys.modules;"
        "assert all(E.gym_id(t) in gym.registry for t in E.TASKS);"
        "assert EnvConfig.get_choice_class('vital_sim') is E.VitalSimEnvConfig"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_observation_action_contract():
    env = gym.make(gym_id("wipe"), goal="orange", image_size=32, max_episode_steps=5)
    obs, info = env.reset(seed=0)
    assert set(obs["pixels"]) == {"front", "wrist", "gelsight"}
    for image in obs["pixels"].values():
        assert image.shape == (32, 32, 3) and image.dtype == np.uint8
    assert obs["agent_pos"].shape == (8,) and obs["agent_pos"].dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(obs["agent_pos"][3:7]), 1.0, atol=1e-5)
    assert env.action_space.shape == (7,)
    for key in ("visual_success", "contact_success", "is_success", "contact_state", "progress"):
        assert key in info
    unwrapped = env.unwrapped
    assert unwrapped.task == unwrapped.task_description == "wipe the orange marks"
    assert env.get_wrapper_attr("_max_episode_steps") == 5
    assert unwrapped.metadata["render_fps"] == 25
    assert env.render().shape == (32, 96, 3)
    steps = 0
    while True:
        *_, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
        if terminated or truncated:
            break
    assert steps == 5
    env.close()


def test_instructions_follow_the_paper():
    assert INSTRUCTIONS[("wipe", "black")] == "wipe the black marks"
    assert INSTRUCTIONS[("pipette", "yellow")] == "transfer the liquid to the yellow cup and return"
    assert "top left corner" in INSTRUCTIONS[("insertion", "left")]


def test_gymnasium_env_checker():
    from gymnasium.utils.env_checker import check_env

    env = VitalSimEnv("insertion", image_size=SMALL)
    check_env(env, skip_render_check=False)
    env.close()


def test_seeded_determinism():
    def rollout(seed: int) -> list[np.ndarray]:
        env = VitalSimEnv("wipe", image_size=24)
        obs, _ = env.reset(seed=seed)
        expert = ScriptedExpert(env, "good", seed=seed)
        expert.reset()
        out = [obs["agent_pos"], obs["pixels"]["front"]]
        for _ in range(30):
            obs, *_ = env.step(expert.act(obs))
            out += [obs["agent_pos"], obs["pixels"]["front"], obs["pixels"]["gelsight"]]
        env.close()
        return out

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=True))


@pytest.mark.parametrize("task", TASKS)
def test_good_experts_succeed(envs, task):
    env = envs[task]
    for goal in GOALS[task]:
        results = [run_expert(env, "good", seed=seed, goal=goal) for seed in range(5)]
        rate = np.mean([r["is_success"] for r in results])
        assert rate >= 0.9, f"{task}/{goal}: good experts succeed in {rate:.0%} of episodes"
        assert all(r["progress"] >= 0.99 for r in results if r["is_success"])


@pytest.mark.parametrize(
    ("task", "quality"),
    [
        ("wipe", "too_light"),
        ("wipe", "partial"),
        ("insertion", "misaligned"),
        ("pipette", "too_light"),
        ("pipette", "too_hard"),
        ("pipette", "too_early"),
    ],
)
def test_poor_contact_fails_contact_success(envs, task, quality):
    for seed in range(2):
        info = run_expert(envs[task], quality, seed=seed)
        assert not info["contact_success"], f"{task}/{quality} seed {seed} reached contact success"
        assert not info["is_success"]


@pytest.mark.parametrize("task", TASKS)
def test_wrong_goal_fails_visual_success(envs, task):
    info = run_expert(envs[task], "wrong_goal", seed=0)
    assert not info["visual_success"]
    assert info["contact_success"], "a wrong-goal demonstration still makes good contact"
    assert not info["is_success"]


def test_contact_labels_track_the_phases(envs):
    good = run_expert(envs["insertion"], "good", seed=1, goal="left")["contact_states"]
    assert good[0] == ContactState.NO_CONTACT
    assert ContactState.HOLDING in good and ContactState.ALIGNED in good and ContactState.JAMMED not in good
    misaligned = run_expert(envs["insertion"], "misaligned", seed=1, goal="left")["contact_states"]
    assert ContactState.JAMMED in misaligned and ContactState.ALIGNED not in misaligned
    wipe = run_expert(envs["wipe"], "good", seed=1)["contact_states"]
    assert ContactState.FIRM in wipe
    pipette = run_expert(envs["pipette"], "good", seed=1)["contact_states"]
    assert ContactState.HOLDING in pipette and ContactState.SQUEEZING in pipette


def test_insertion_reports_how_far_the_peg_is_from_the_commanded_hole(envs):
    env = envs["insertion"]
    _, info = env.reset(seed=1, options={"goal": "left"})
    # the offset is what the approach term of the progress counts: all of the start distance at first
    assert info["goal_offset"] == pytest.approx(env.task_logic.start_distance) and info["progress"] < 1e-6
    good = [info["goal_offset"] for _, info in expert_episode(env, "good", 1, "left")]
    misaligned = [info["goal_offset"] for _, info in expert_episode(env, "misaligned", 1, "left")]
    # the good expert ends in the hole, within the alignment tolerance; the misaligned one never comes in it
    assert good[-1] < InsertionTask.ALIGN_TOLERANCE < min(misaligned)


def test_tactile_imprint_grows_with_force():
    renderer = GelSightRenderer(48)
    g = renderer.config.grid
    # A cylinder (the peg) lying against the gel face along its rows.
    pad_pos, pad_mat = np.zeros(3), np.eye(3).ravel()
    peg = (GEOM_CYLINDER, np.array([0.01, 0.03, 0.0]), np.array([0.0, 0.01, 0.0]), np.eye(3).ravel())
    gap = renderer.gap_map(pad_pos, pad_mat, [peg])
    # The gel points nearest the peg's axis sit half a grid cell beside it: gap sqrt(c^2 + r^2) - r there.
    half_cell, radius = renderer.config.pad_half_u / g, 0.01
    assert gap.shape == (g, g)
    assert gap.min() == pytest.approx(np.hypot(half_cell, radius) - radius, abs=1e-9)
    idle = renderer.render(None, 0.0).astype(float)
    areas, energies, depths = [], [], []
    for force in (1.0, 3.0, 6.0, 10.0, 15.0, 25.0):
        height = renderer.height_map(gap, force)
        image = renderer.render(gap, force).astype(float)
        areas.append((height > 1e-5).mean())
        depths.append(height.max())
        energies.append(np.abs(image - idle).mean())
    assert np.all(np.diff(depths) > 0) and np.all(np.diff(energies) > 0)
    assert np.all(np.diff(areas) >= 0) and areas[-1] > 2 * areas[0]


@pytest.mark.parametrize(("task", "far_m", "min_steps"), [("insertion", 0.05, 10), ("pipette", 0.04, 8)])
def test_first_approach_spans_several_chunks(envs, task, far_m, min_steps):
    """The expert closes in on a far object (the peg, the bulb) over more than one 8-action chunk (a
    chunked policy imitating it sees the object again on the way), then grasps it."""
    env = envs[task]
    far = 0
    for seed in range(24):
        expert = ScriptedExpert(env, "good", seed=seed)
        obs, _ = env.reset(seed=seed)
        expert.reset()
        target, tcp = env.task_logic.object_pos()[:2], env.data.site("tcp").xpos[:2].copy()
        if np.abs(target - tcp).max() < far_m:
            continue
        far += 1
        step = 0
        while np.linalg.norm(env.data.site("tcp").xpos[:2] - target) >= 0.005 and step < 150:
            obs, *_ = env.step(expert.act(obs))
            step += 1
        assert step > min_steps, (
            f"seed {seed}: over a {task} object {100 * np.abs(target - tcp).max():.1f} cm away in {step} steps"
        )
        while not env.task_logic.grasped and step < 150:
            obs, *_ = env.step(expert.act(obs))
            step += 1
        assert env.task_logic.grasped, f"seed {seed}: the expert did not grasp the {task} object"
    assert far >= 3


def test_grip_force_reaches_the_gel(envs):
    """Closing harder on the peg raises the measured pad force and the imprint in the tactile image."""
    env = envs["insertion"]
    env.reset(seed=0)
    peg = env.task_logic.object_pos()
    expert = ScriptedExpert(env, "good", seed=0)
    expert.reset()
    for action in expert._goto([peg[0], peg[1], peg[2] + 0.02], yaw=0.0, grip=-1.0):
        env.step(action)
    idle = env.tactile.render(None, 0.0).astype(float)
    forces, energies = [], []
    for force in (3.0, 8.0, 14.0):
        action = np.zeros(7, np.float32)
        action[6] = grip_command(0.010, force)
        for _ in range(6):
            obs, *_ = env.step(action)
        forces.append(env.contact.gel_force)
        energies.append(np.abs(obs["pixels"]["gelsight"].astype(float) - idle).mean())
    assert np.all(np.diff(forces) > 1.0) and np.all(np.diff(energies) > 0)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="env.task"):
        VitalSimEnvConfig(task="cook")
    with pytest.raises(ValueError, match="env.goal"):
        VitalSimEnvConfig(task="insertion", goal="orange")
    with pytest.raises(ValueError, match="quality_mix key 'sloppy'"):
        validate_quality_mix("wipe", {"sloppy": 1.0})
    cfg = VitalSimEnvConfig(task="pipette", goal="blue", image_size=64)
    assert cfg.episode_length == 240 and cfg.gym_id == gym_id("pipette")
    assert cfg.features["pixels/gelsight"].shape == (64, 64, 3)
    assert cfg.features_map["pixels/gelsight"] == "observation.images.gelsight"
    assert cfg.gym_kwargs["max_episode_steps"] == 240


def test_episode_log_records_each_outcome_once(tmp_path):
    log = tmp_path / "episodes.jsonl"
    env = VitalSimEnv("wipe", "black", image_size=16, episode_length=12, episode_log=str(log))
    for seed in (5, 6):
        env.reset(seed=seed)
        done = False
        while not done:
            _, _, terminated, truncated, info = env.step(np.zeros(7, np.float32))
            done = terminated or truncated
    env.close()
    import json

    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert [r["seed"] for r in rows] == [5, 6]
    assert all(r["goal"] == "black" and r["steps"] == 12 and r["is_success"] is False for r in rows)
    assert rows[-1]["visual_success"] == info["visual_success"]
    assert rows[-1]["contact_success"] == info["contact_success"]
    assert rows[0]["grasped_steps"] == 0 and rows[0]["contact_state_steps"] == {"no_contact": 12}
    assert len(rows[0]["progress_trace"]) == len(rows[0]["erased_trace"]) == 2  # steps 10 and 12


def test_episode_log_counts_grasp_and_contact_states_of_an_expert_wipe(tmp_path):
    import json

    log = tmp_path / "episodes.jsonl"
    env = VitalSimEnv("wipe", "orange", image_size=16, episode_log=str(log))
    obs, _ = env.reset(seed=3)
    expert = ScriptedExpert(env, "good", seed=3)
    expert.reset()
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        done = terminated or truncated
    env.close()
    (row,) = [json.loads(line) for line in log.read_text().splitlines()]
    assert row["is_success"] and 0 < row["grasped_steps"] <= row["steps"]
    assert (
        row["contact_state_steps"].get("firm", 0) > 0
        and sum(row["contact_state_steps"].values()) == row["steps"]
    )
    erased = row["erased_trace"]
    assert len(erased) == -(-row["steps"] // row["trace_every"]) and erased[-1] == round(row["erased"], 4)
    assert erased == sorted(erased) and erased[0] == 0.0 < erased[-1]  # marks stay erased
    assert row["progress_trace"][-1] == round(row["progress"], 4)


def test_pipette_transfer_stage_passes_the_phase_threshold_before_the_squeeze(envs):
    """The plan switches to "grasp heavily" when the transfer stage's visual progress passes 0.7: that has
    to happen over the commanded cup, before the liquid flows, and the stage must not fall back after."""
    from lerobot_vital.experiment.diagnostics import goal_hold_progress
    from lerobot_vital.verifiers.task_texts import stage_progress

    infos = [info for _, info in expert_episode(envs["pipette"], "good", seed=1, goal="yellow")]
    transfer = np.array([stage_progress(i["progress"], 2, 0) for i in infos])
    squeeze = [i["contact_state"] == ContactState.SQUEEZING for i in infos]
    first_squeeze = squeeze.index(True)
    switch = int(np.argmax(transfer > 0.7))
    assert transfer[0] < 0.1 and transfer[switch] > 0.7
    assert switch <= first_squeeze, f"phase switch at step {switch}, squeeze starts at {first_squeeze}"
    assert infos[switch]["transferred"] == 0.0
    assert transfer[switch:].min() > 0.7 and infos[-1]["progress"] >= 0.99
    # the contact stage's start (benchmarks/candidate_room.py): tip over the commanded cup, nothing in it yet
    progress = np.array([i["progress"] for i in infos])
    first_flow = [i["transferred"] > 0 for i in infos].index(True)
    assert progress[:first_flow].max() == pytest.approx(goal_hold_progress("pipette"))
    assert progress[first_flow] > goal_hold_progress("pipette")
    wrong = [info for _, info in expert_episode(envs["pipette"], "wrong_goal", seed=1, goal="yellow")]
    assert max(stage_progress(i["progress"], 2, 0) for i in wrong) < 0.5


def test_pipette_dropper_dropped_by_the_cup_earns_no_transfer_progress(envs):
    """Carrying counts only while the dropper is held: the expert brings it over the commanded cup, then
    the gripper opens there; the tip stays by the cup, the transfer stage's progress goes with the grasp."""
    from lerobot_vital.experiment.diagnostics import goal_hold_progress

    env = envs["pipette"]
    obs, info = env.reset(seed=1, options={"goal": "yellow"})
    expert = ScriptedExpert(env, "good", seed=1)
    expert.reset()
    while info["progress"] < goal_hold_progress("pipette") - 1e-6:
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        assert not (terminated or truncated), "the expert never reached the commanded cup"
    task = env.task_logic
    assert task.grasped and info["transferred"] == 0.0
    open_gripper = np.zeros(7, np.float32)
    open_gripper[6] = -1.0
    for _ in range(15):
        obs, _, _, _, info = env.step(open_gripper)
    assert not task.grasped
    assert np.linalg.norm(task.tip()[:2] - task.cups["yellow"]) < 2 * task.CUP_REACH  # dropped by the cup
    assert info["progress"] == pytest.approx(0.0, abs=1e-6)


def test_wipe_progress_rises_with_the_grasp_and_the_carry_before_any_mark_is_erased(envs):
    """The wiping progress counts the stages a progress model sees (eraser held, carried to the commanded
    region) before the erasing share, so it is not flat through the first third of an episode; carrying
    the eraser to the other region earns nothing past the grasp."""
    task = envs["wipe"].task_logic
    infos = [info for _, info in expert_episode(envs["wipe"], "good", seed=1, goal="black")]
    progress, erased = np.array([i["progress"] for i in infos]), np.array([i["erased"] for i in infos])
    first_erase = int(np.argmax(erased > 0))
    assert progress[0] < 0.01 and first_erase > 10
    before = progress[:first_erase]
    assert before.max() >= task.HOLD_WEIGHT + 0.9 * task.REACH_WEIGHT
    assert before.max() <= task.HOLD_WEIGHT + task.REACH_WEIGHT + 1e-6
    assert progress[-1] == 1.0 and infos[-1]["is_success"]
    wrong = [info for _, info in expert_episode(envs["wipe"], "wrong_goal", seed=1, goal="black")]
    assert max(i["progress"] for i in wrong) <= task.HOLD_WEIGHT + 0.05
    assert max(i["erased"] for i in wrong) == 0.0
