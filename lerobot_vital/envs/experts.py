"""Scripted experts producing the paper's mixed-quality demonstrations.

Each expert reads privileged simulator state (object poses, ink, liquid) from the unwrapped
`VitalSimEnv`, commits to one goal for the whole episode, and executes a waypoint script whose contact
behaviour depends on `quality`:

- wipe: `good` (firm pressure, full coverage), `too_light` (pressure below the erase threshold), `partial`
  (firm pressure, stops after part of the marks), `wrong_goal` (good wipe of the other marks).
- insertion: `good` (peg aligned to the hole within ~0.3 mm), `misaligned` (2.5-4 mm lateral error: the
  peg jams on the fixture), `wrong_goal`.
- pipette: `good` (light hold, firm squeeze over the cup), `too_light` (squeeze below the release force),
  `too_hard` (squeeze above the splash force), `too_early` (squeezes in transit and spills),
  `wrong_goal`.

Per-episode style (speed, waypoint jitter, action noise, press depth / grip force) is sampled from the
expert's own generator, so demonstrations are varied but reproducible from a seed.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from lerobot_vital.envs import scene
from lerobot_vital.envs.tasks import GOALS, PipetteTask

QUALITIES = {
    "wipe": ("good", "too_light", "partial", "wrong_goal"),
    "insertion": ("good", "misaligned", "wrong_goal"),
    "pipette": ("good", "too_light", "too_hard", "too_early", "wrong_goal"),
}
DEFAULT_QUALITY_MIX = {
    "wipe": {"good": 0.6, "too_light": 0.25, "partial": 0.15},
    "insertion": {"good": 0.6, "misaligned": 0.4},
    "pipette": {"good": 0.55, "too_light": 0.15, "too_hard": 0.15, "too_early": 0.15},
}
# Speed of the first approach to a randomly placed object (the peg, the pipette's bulb; 1 = MAX_DELTA_POS
# per step): slow enough that
# the approach spans several 8-action chunks, as a teleoperator's does, so the demonstrations hold the
# visually servoed approach a chunked policy can imitate (at full speed it lands in one chunk, which the
# policy must then aim open loop from the first frame).
REACH_SPEED = 0.45
# Pad force per metre of finger squeeze, measured on the coupled two-finger gripper (both fingers are
# position actuated with kp = FINGER_KP; the joint equality shares the load).
GRIP_STIFFNESS = scene.FINGER_KP


def validate_quality_mix(task: str, mix: dict[str, float]) -> dict[str, float]:
    """Normalised copy of `mix`; raises naming the offending key if a quality is unknown for `task`."""
    if not mix:
        raise ValueError(f"quality_mix for task {task!r} is empty")
    for key, value in mix.items():
        if key not in QUALITIES[task]:
            raise ValueError(f"quality_mix key {key!r} is not a quality of task {task!r}: {QUALITIES[task]}")
        if value < 0:
            raise ValueError(f"quality_mix[{key!r}]={value}: fractions must be >= 0")
    total = sum(mix.values())
    if total <= 0:
        raise ValueError(f"quality_mix for task {task!r} sums to {total}: needs a positive fraction")
    return {k: v / total for k, v in mix.items()}


def grip_command(object_half_width: float, force: float) -> float:
    """Continuous gripper action in [-1, 1] that squeezes an object of the given half width with `force` N."""
    q_target = object_half_width - force / GRIP_STIFFNESS
    return float(np.clip(1.0 - 2.0 * q_target / scene.FINGER_OPEN, -1.0, 1.0))


class ScriptedExpert:
    """Waypoint expert for one `VitalSimEnv`; call `reset()` after each `env.reset()`, then `act()`."""

    def __init__(self, env, quality: str = "good", seed: int | None = None):
        self.env = env.unwrapped
        task = self.env.task_name
        if quality not in QUALITIES[task]:
            raise ValueError(f"quality={quality!r}: expected one of {QUALITIES[task]} for task {task!r}")
        self.quality = quality
        self.rng = np.random.default_rng(seed)
        self._script: Iterator[np.ndarray] | None = None
        self.target_goal = ""

    def reset(self) -> None:
        env = self.env
        goals = GOALS[env.task_name]
        self.target_goal = env.goal
        if self.quality == "wrong_goal":
            self.target_goal = goals[1 - goals.index(env.goal)]
        self.speed = self.rng.uniform(0.75, 1.0)
        self.noise = self.rng.uniform(0.02, 0.08)
        self._script = {"wipe": self._wipe, "insertion": self._insertion, "pipette": self._pipette}[
            env.task_name
        ]()

    def act(self, observation: dict | None = None) -> np.ndarray:
        """(7,) float32 action for the current env state; holds still once the script is done."""
        if self._script is None:
            raise RuntimeError("call ScriptedExpert.reset() after env.reset() before act()")
        try:
            return next(self._script)
        except StopIteration:
            return self._action(np.zeros(3), 0.0, self._grip)

    # --- motion primitives ----------------------------------------------------------------------------
    _grip = -1.0

    def _action(self, move: np.ndarray, yaw: float, grip: float) -> np.ndarray:
        action = np.zeros(7, np.float32)
        action[:3] = move + self.rng.normal(0.0, self.noise, 3) * (np.abs(move) > 0.05)
        action[5] = yaw
        action[6] = grip
        return np.clip(action, -1.0, 1.0)

    def _goto(
        self,
        xyz,
        yaw: float | None = None,
        grip: float | None = None,
        speed: float = 1.0,
        tol: float = 0.0015,
        settle: bool = True,
        max_steps: int = 80,
    ) -> Iterator[np.ndarray]:
        """Move the setpoint to `xyz` (and `yaw`); with `settle` also wait for the tcp to arrive."""
        from lerobot_vital.envs.vital_sim_env import MAX_DELTA_POS, MAX_DELTA_YAW

        env = self.env
        if grip is not None:
            self._grip = grip
        xyz = np.asarray(xyz, float)
        for _ in range(max_steps):
            delta = xyz - env.setpoint[:3]
            dyaw = 0.0 if yaw is None else yaw - env.setpoint[3]
            tcp_err = np.linalg.norm(env.data.site("tcp").xpos - xyz)
            if np.linalg.norm(delta) < tol and abs(dyaw) < 0.01 and (not settle or tcp_err < 3 * tol):
                return
            limit = speed * self.speed
            move = np.clip(delta / MAX_DELTA_POS, -limit, limit)
            yield self._action(move, float(np.clip(dyaw / MAX_DELTA_YAW, -1, 1)), self._grip)

    def _hold(self, steps: int, grip: float | None = None) -> Iterator[np.ndarray]:
        if grip is not None:
            self._grip = grip
        for _ in range(steps):
            yield self._action(np.zeros(3), 0.0, self._grip)

    def _tcp(self) -> np.ndarray:
        return self.env.data.site("tcp").xpos.copy()

    # --- wipe ------------------------------------------------------------------------------------------
    def _wipe(self) -> Iterator[np.ndarray]:
        task, rng = self.env.task_logic, self.rng
        ez = scene.ERASER_HALF[2]
        pos, yaw = task.object_pos(), task.object_yaw()
        grasp_z = scene.BOARD_TOP + 2 * ez - rng.uniform(0.005, 0.009)
        yield from self._goto([pos[0], pos[1], grasp_z + 0.04], yaw=yaw, grip=-1.0)
        yield from self._goto([pos[0], pos[1], grasp_z])
        yield from self._hold(4, grip=1.0)
        yield from self._goto(self._tcp() + [0, 0, 0.04], yaw=0.0)
        # Plan in eraser coordinates: the eraser sits at an offset from the tcp once grasped.
        offset = task.object_pos() - self._tcp()  # (3,)
        contact_z = self._tcp()[2] + (scene.BOARD_TOP - (task.object_pos()[2] - ez))
        if self.quality == "too_light":
            depth = rng.uniform(0.0, 0.0015)
        else:
            depth = rng.uniform(0.010, 0.013)
        sign = task.SIDE_OF_GOAL[self.target_goal]
        side_index = 0 if sign > 0 else 1
        inked = task.cells[task.ink[side_index] > 0.02]
        lo, hi = inked.min(axis=0), inked.max(axis=0)
        hx, hy = scene.ERASER_HALF[:2]
        row_step = 2 * hx - rng.uniform(0.018, 0.024)
        n_rows = max(int(np.ceil((hi[0] - lo[0]) / row_step)), 0) + 1
        if n_rows > 1:
            rows_x = np.linspace(lo[0] + hx - 0.01, hi[0] - hx + 0.01, n_rows)
        else:
            rows_x = np.array([0.5 * (lo[0] + hi[0])])
        if self.quality == "partial":
            rows_x = rows_x[: max(1, len(rows_x) // 2)]
        y_ends = (lo[1] - hy + 0.002 + rng.uniform(-0.003, 0.0), hi[1] + hy - 0.002 + rng.uniform(0.0, 0.003))
        lift_z = self._tcp()[2]
        start = np.array([rows_x[0], y_ends[0] if sign > 0 else y_ends[1]]) - offset[:2]
        yield from self._goto([start[0], start[1], lift_z])
        press_z = contact_z - depth
        yield from self._goto([start[0], start[1], press_z], speed=0.6, settle=False)
        yield from self._hold(2)
        forward = sign > 0
        for x in rows_x:
            y_from, y_to = (y_ends[0], y_ends[1]) if forward else (y_ends[1], y_ends[0])
            yield from self._goto([x - offset[0], y_from - offset[1], press_z], speed=0.8, settle=False)
            yield from self._goto([x - offset[0], y_to - offset[1], press_z], speed=1.0, settle=False)
            forward = not forward
        # A careful wiper goes back over what is left (a partial wipe does not).
        for _ in range(2 if self.quality in ("good", "wrong_goal") else 0):
            left = task.cells[task.ink[side_index] > 0.05]
            if len(left) == 0:
                break
            x = float(np.clip(left[:, 0].mean(), lo[0], hi[0]))
            y0, y1 = left[:, 1].min() - hy + 0.004, left[:, 1].max() + hy - 0.004
            yield from self._goto([x - offset[0], y0 - offset[1], press_z], speed=0.8, settle=False)
            yield from self._goto([x - offset[0], y1 - offset[1], press_z], speed=0.8, settle=False)
        yield from self._goto(self.env.setpoint[:3] + [0, 0, depth + 0.04], speed=1.0)

    # --- insertion -------------------------------------------------------------------------------------
    def _insertion(self) -> Iterator[np.ndarray]:
        task, rng = self.env.task_logic, self.rng
        pos = task.object_pos()
        top = pos[2] + scene.PEG_HALF_LENGTH
        grasp_z = top - rng.uniform(0.010, 0.014)
        grip = grip_command(scene.PEG_RADIUS, rng.uniform(9.0, 12.0))
        yield from self._goto([pos[0], pos[1], grasp_z + 0.05], yaw=0.0, grip=-1.0, speed=REACH_SPEED)
        yield from self._goto([pos[0], pos[1], grasp_z], speed=0.7)
        yield from self._hold(5, grip=grip)
        yield from self._goto(self._tcp() + [0, 0, 0.09], speed=0.8)
        hole = task.holes[task.GOAL_HOLE[self.target_goal]]
        error = np.zeros(2)
        if self.quality == "misaligned":
            angle = rng.uniform(0, 2 * np.pi)
            error = rng.uniform(0.0025, 0.004) * np.array([np.cos(angle), np.sin(angle)])
        else:
            error = rng.normal(0.0, 0.00015, 2)

        def tcp_over_hole(height: float) -> np.ndarray:
            offset = task.peg_bottom() - self._tcp()
            xy = hole + error - offset[:2]
            return np.array([xy[0], xy[1], scene.FIXTURE_HEIGHT + height - offset[2]])

        yield from self._goto(tcp_over_hole(0.03))
        yield from self._goto(tcp_over_hole(0.006), speed=0.5)
        yield from self._hold(3)
        yield from self._goto(tcp_over_hole(0.004), speed=0.3, tol=0.0005)
        yield from self._goto(tcp_over_hole(-0.024), speed=0.3, settle=False, max_steps=40)
        yield from self._hold(3)
        yield from self._hold(4, grip=-1.0)
        yield from self._goto(self._tcp() + [0, 0, 0.06])

    # --- pipette ---------------------------------------------------------------------------------------
    def _pipette(self) -> Iterator[np.ndarray]:
        task: PipetteTask = self.env.task_logic
        rng = self.rng
        bulb = task.object_pos()
        half_width = scene.BULB_HALF[1]
        hold = grip_command(half_width, rng.uniform(2.5, 4.0))
        squeeze_force = {
            "too_light": rng.uniform(4.5, 6.5),
            "too_hard": rng.uniform(21.0, 23.0),
        }.get(self.quality, rng.uniform(11.0, 14.0))
        squeeze = grip_command(half_width, squeeze_force)
        transit = 0.09
        yield from self._goto([bulb[0], bulb[1], bulb[2] + 0.05], yaw=0.0, grip=-1.0, speed=REACH_SPEED)
        yield from self._goto([bulb[0], bulb[1], bulb[2] + rng.uniform(-0.002, 0.002)], speed=0.7)
        yield from self._hold(5, grip=hold)
        yield from self._goto(self._tcp() + [0, 0, transit], speed=0.8)
        cup = task.cups[self.target_goal] + rng.normal(0.0, 0.004, 2)
        tip_offset = task.tip() - self._tcp()
        above_cup = np.array([cup[0] - tip_offset[0], cup[1] - tip_offset[1], self._tcp()[2]])
        if self.quality == "too_early":
            midway = 0.5 * (self._tcp() + above_cup)
            yield from self._goto(midway)
            yield from self._hold(10, grip=squeeze)
            yield from self._hold(2, grip=hold)
        yield from self._goto(above_cup)
        pour_z = scene.CUP_HEIGHT + rng.uniform(0.015, 0.03) - tip_offset[2]
        yield from self._goto([above_cup[0], above_cup[1], pour_z], speed=0.6)
        for _ in range(45):
            if task.remaining <= 1e-3:
                break
            yield from self._hold(1, grip=squeeze)
        yield from self._hold(3, grip=hold)
        yield from self._goto([above_cup[0], above_cup[1], above_cup[2]])
        red = task.red_cup() + rng.normal(0.0, 0.002, 2)
        tip_offset = task.tip() - self._tcp()
        yield from self._goto([red[0] - tip_offset[0], red[1] - tip_offset[1], self._tcp()[2]])
        place_z = scene.CUP_HEIGHT + 0.004 - tip_offset[2]
        yield from self._goto(
            [red[0] - tip_offset[0], red[1] - tip_offset[1], place_z], speed=0.5, settle=False
        )
        yield from self._hold(4)
        yield from self._hold(4, grip=-1.0)
        yield from self._goto(self._tcp() + [0, 0, 0.05])


def expert_episode(env, quality: str, seed: int, goal: str | None = None):
    """Run one scripted episode, yielding ``(obs, info)`` after the reset and after every step."""
    obs, info = env.reset(seed=seed, options={"goal": goal} if goal else None)
    expert = ScriptedExpert(env, quality, seed=seed)
    expert.reset()
    yield obs, info
    for _ in range(env._max_episode_steps):
        obs, _, terminated, truncated, info = env.step(expert.act(obs))
        yield obs, info
        if terminated or truncated:
            return
