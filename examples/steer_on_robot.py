"""Steer a saved ViTaL policy from Python, in the control loop a robot runs.

The loop is the one a real robot needs: read the cameras, the GelSight image and the proprioceptive state,
build a LeRobot batch, ask the steered policy for the next action, send it. Here the simulated benchmark
stands in for the robot (``SimRobot``); on hardware, replace its two methods with your camera / sensor
reads and your controller's command. The policy keeps its own queue: it steers a new chunk (N candidates,
world-model lookahead, visual selection, tactile edit) every ``n_action_steps`` calls and returns queued
actions in between.

    python examples/steer_on_robot.py --policy_path=checkpoints/vital_sim/wipe \\
        --instruction="wipe the orange marks" --steps=24

Each steering step prints its phase and text objectives, the chosen candidate, its visual reward, the tactile
rewards of the edit and the timing breakdown (``policy.trace`` holds the whole record). With
``--rerun_path=steering.rrd`` every steering step is also recorded for the rerun viewer (``rerun
steering.rrd``): the real frames, each candidate's imagined frame and scores, the chosen and edited chunks.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch


def load(policy_path: str, mode: str, device: str, rerun_path: str | None = None):
    """The steered policy with the base policy's pre/post-processors (normalisation of observations and
    un-normalisation of actions), as ``lerobot-eval --policy.path`` loads them; with ``rerun_path`` it
    records every steering step to that ``.rrd`` file."""
    from lerobot.configs.policies import PreTrainedConfig

    from lerobot_vital.scripts.record_sim import load_policy

    if not (Path(policy_path) / "config.json").is_file():
        raise FileNotFoundError(f"--policy_path {policy_path}: no config.json (not a saved steered policy)")
    kind = PreTrainedConfig.from_pretrained(policy_path).type
    if kind != "vital_steered":
        raise ValueError(f"--policy_path {policy_path}: a {kind!r} policy, expected 'vital_steered'")
    return load_policy(policy_path, device, mode=mode, rerun_path=rerun_path)


def to_batch(frames: dict[str, np.ndarray], state: np.ndarray, instruction: str) -> dict:
    """One LeRobot observation batch, as ``lerobot-eval`` builds it from an env's observation: each
    ``observation.images.<name>`` from an (H, W, 3) uint8 frame as (1, 3, H, W) float in [0, 1],
    ``observation.state`` as (1, D) float, and the instruction as ``task``."""
    from lerobot_vital.scripts.record_sim import observation_batch

    for name, frame in frames.items():
        if frame.ndim != 3 or frame.shape[-1] != 3 or frame.dtype != np.uint8:
            raise ValueError(
                f"camera {name!r}: expected an (H, W, 3) uint8 frame, got {frame.shape} {frame.dtype}"
            )
    state = np.asarray(state, dtype=np.float32)
    return observation_batch({"pixels": dict(frames), "agent_pos": state}, instruction)


def check_inputs(policy, batch: dict) -> None:
    """Name every observation the steered policy needs that the robot did not provide."""
    needed = set(policy.base.config.input_features)
    if policy.world_model is not None:
        needed |= set(policy.world_model.camera_keys)
        if policy.world_model.tactile_key is not None:
            needed.add(policy.world_model.tactile_key)
    missing = sorted(needed - set(batch))
    if missing:
        have = sorted(k for k in batch if k != "task")
        raise KeyError(f"the robot's observation lacks {missing} (it has {have})")


class SimRobot:
    """The simulated benchmark as a robot: ``observe`` returns camera frames by name and the state,
    ``act`` sends one raw action. Replace both on hardware."""

    def __init__(self, task: str, goal: str, image_size: int, seed: int):
        from lerobot_vital.envs.vital_sim_env import VitalSimEnv

        self.env = VitalSimEnv(task, goal, image_size)
        self.obs, self.info = self.env.reset(seed=seed, options={"goal": goal})

    def observe(self) -> tuple[dict[str, np.ndarray], np.ndarray]:
        return dict(self.obs["pixels"]), self.obs["agent_pos"]

    def act(self, action: np.ndarray) -> bool:
        self.obs, _, terminated, truncated, self.info = self.env.step(action)
        return terminated or truncated


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--policy_path", default="checkpoints/vital_sim/wipe")
    parser.add_argument(
        "--instruction", default="wipe the orange marks", help="a task text of the phase plan"
    )
    parser.add_argument(
        "--mode", default="vital", help="vital, visual_lookahead, tactile_guidance, base, ..."
    )
    parser.add_argument("--steps", type=int, default=24, help="control steps to run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--task", default="wipe", help="the simulated task (stand-in robot only)")
    parser.add_argument("--goal", default="orange", help="the simulated scene's goal (stand-in robot only)")
    parser.add_argument(
        "--rerun_path", default=None, help="record every steering step to this .rrd file (rerun <file>)"
    )
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be at least 1, got {args.steps}")

    policy, pre, post = load(args.policy_path, args.mode, args.device, args.rerun_path)
    camera = policy.config.verifier_camera
    robot = SimRobot(
        args.task, args.goal, int(policy.base.config.input_features[camera].shape[-1]), args.seed
    )
    torch.manual_seed(args.seed)
    policy.reset()  # at the start of every episode: empties the queues, restarts the phase plan
    steering = []
    for step in range(args.steps):
        frames, state = robot.observe()
        batch = to_batch(frames, state, args.instruction)
        if step == 0:
            check_inputs(policy, batch)
        policy.last_steering = None
        with torch.inference_mode():
            action = post(policy.select_action(pre(batch))).squeeze(0).cpu().numpy()
        if policy.last_steering is not None:  # this call steered a new chunk
            record = policy.trace[-1]
            steering.append(record)
            shown = (
                "phase",
                "visual_text",
                "tactile_text",
                "chosen",
                "visual_reward",
                "edit_rewards",
                "timing_ms",
            )
            print(json.dumps({"step": step, **{k: record[k] for k in shown}}, default=float))
        if robot.act(action):
            break
    if policy.recording is not None:
        policy.recording.close()
    info = {k: robot.info[k] for k in ("progress", "is_success") if k in robot.info}
    summary = {"steps": step + 1, "steering_steps": len(steering), "info": info}
    print(json.dumps(summary, default=float))
    return summary


if __name__ == "__main__":
    main()
