"""`VitalSimEnv`: the gymnasium env of the ViTaL visuo-tactile benchmark (wipe, insertion, pipette).

Observation: `{"pixels": {"front": (S, S, 3) uint8, "wrist": (S, S, 3) uint8, "gelsight": (S, S, 3) uint8},
"agent_pos": (8,) float32}` with agent_pos = [tcp x, y, z, quaternion w, x, y, z, gripper width].
Action: (7,) float32 in [-1, 1] = [dx, dy, dz, droll, dpitch, dyaw, gripper], position/yaw scaled by
`MAX_DELTA_POS` / `MAX_DELTA_YAW` per step. Roll and pitch are ignored (the gripper has no such joints).
The deltas move a Cartesian setpoint (not the measured pose), so holding a setpoint below a surface presses
into it with ~1 N per mm; the setpoint is kept within `MAX_LEAD` of the tool centre point. Gripper: wipe
is binary (> 0 closes, as the paper's wiping robot); insertion and pipette map [-1, 1] linearly to
finger targets from fully open to fully closed, so the grip force is continuous.
"""

from __future__ import annotations

import collections
import json
import os

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lerobot_vital.envs import scene
from lerobot_vital.envs.tactile import GelSightRenderer
from lerobot_vital.envs.tasks import (
    DEFAULT_EPISODE_LENGTH,
    GOALS,
    TASK_CLASSES,
    TASKS,
    ContactState,
    ContactSummary,
)

os.environ.setdefault("MUJOCO_GL", "egl")
# Mesa's CPU rasteriser spawns one thread per host core by default; at 96x96 that costs more than it
# saves (measured 3.6 ms vs 1.6 ms for two views), and it keeps each env on one core.
os.environ.setdefault("LP_NUM_THREADS", "1")
import mujoco  # noqa: E402  (the variables above must be set first)

MAX_DELTA_POS = 0.01  # m per step
MAX_DELTA_YAW = 0.05  # rad per step
MAX_LEAD = 0.03  # m: largest setpoint-to-tcp distance
WORKSPACE_LOW = np.array([-0.30, -0.30, 0.0])
WORKSPACE_HIGH = np.array([0.40, 0.30, 0.35])
WIPE_CLOSED = 0.006  # m: binary-gripper finger target when closed (~13 N grip on the eraser)
FORCE_SAMPLES = 4  # contact-force samples per control step (the substeps are split into this many chunks)
TRACE_EVERY = 10  # steps between the episode log's progress (and erased) samples


class VitalSimEnv(gym.Env):
    """Simulated visuo-tactile manipulation task; see the module docstring for spaces."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(round(1.0 / scene.CONTROL_DT))}

    def __init__(
        self,
        task: str = "wipe",
        goal: str = "random",
        image_size: int = 96,
        episode_length: int | None = None,
        render_mode: str | None = "rgb_array",
        episode_log: str | None = None,
    ):
        if task not in TASKS:
            raise ValueError(f"task={task!r}: expected one of {TASKS}")
        if goal != "random" and goal not in GOALS[task]:
            raise ValueError(f"goal={goal!r}: expected 'random' or one of {GOALS[task]} for task {task!r}")
        if image_size < 16:
            raise ValueError(f"image_size={image_size}: must be >= 16")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: only 'rgb_array' is supported")
        self.task_name = task
        self.goal_mode = goal
        self.image_size = image_size
        self.render_mode = render_mode
        self._max_episode_steps = episode_length or DEFAULT_EPISODE_LENGTH[task]

        spec = scene.SCENES[task](image_size)
        self.model = mujoco.MjModel.from_xml_string(spec.xml)
        self.data = mujoco.MjData(self.model)
        self.home = spec.home
        self.task_logic = TASK_CLASSES[task](self.model, self.data, spec.home)
        self._renderer: mujoco.Renderer | None = None
        self.tactile = GelSightRenderer(image_size)

        m = self.model
        self._gel_id = m.geom("gel").id
        self._left_id = m.geom("pad_left").id
        self._gel_body = m.body("finger_right").id
        self._tcp_site = m.site("tcp").id
        self._ee_body = m.body("ee").id
        self._pairs = {}  # name -> (is in group a, is in group b), boolean masks over geom ids
        for name, (a, b) in self.task_logic.force_pairs.items():
            in_a, in_b = np.zeros(m.ngeom, bool), np.zeros(m.ngeom, bool)
            in_a[[m.geom(n).id for n in a]] = True
            in_b[[m.geom(n).id for n in b]] = True
            self._pairs[name] = (in_a, in_b)
        self._arm_qpos = [m.joint(n).qposadr[0] for n in ("ee_x", "ee_y", "ee_z", "ee_yaw")]
        self._finger_qpos = [m.joint(n).qposadr[0] for n in ("finger_left", "finger_right")]
        self._substeps = scene.SUBSTEPS // FORCE_SAMPLES
        self._tangent_rows = np.array([1, 2])  # efc rows of a contact's two tangential forces

        s = image_size
        image = spaces.Box(0, 255, (s, s, 3), np.uint8)
        self.observation_space = spaces.Dict(
            {
                "pixels": spaces.Dict({"front": image, "wrist": image, "gelsight": image}),
                "agent_pos": spaces.Box(-np.inf, np.inf, (8,), np.float32),
            }
        )
        self.action_space = spaces.Box(-1.0, 1.0, (7,), np.float32)

        self.setpoint = np.zeros(4)  # x, y, z, yaw
        self.finger_target = scene.FINGER_OPEN
        self.contact = ContactSummary()
        self._images: dict[str, np.ndarray] = {}
        self._step = 0
        self.goal = GOALS[task][0]
        self.episode_log = episode_log
        self._episode_seed: int | None = None
        self._logged = False

    # --- LeRobot-facing attributes -------------------------------------------------------------------
    @property
    def task(self) -> str:
        """Instruction of the current episode (LeRobot passes it to the policy as `task`)."""
        return self.task_logic.instruction

    @property
    def task_description(self) -> str:
        return self.task_logic.instruction

    # --- gym API ---------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._episode_seed, self._logged = seed, False
        goal = (options or {}).get("goal", self.goal_mode)
        if goal == "random":
            goal = GOALS[self.task_name][int(self.np_random.integers(2))]
        if goal not in GOALS[self.task_name]:
            raise ValueError(f"options['goal']={goal!r}: expected one of {GOALS[self.task_name]}")
        self.goal = goal
        mujoco.mj_resetData(self.model, self.data)
        x, y, z, yaw = self.home
        for adr, value in zip(self._arm_qpos, self.home, strict=True):
            self.data.qpos[adr] = value
        for adr in self._finger_qpos:
            self.data.qpos[adr] = scene.FINGER_OPEN
        self.task_logic.reset(goal, self.np_random)
        self.setpoint = np.array([x, y, z, yaw], float)
        self.finger_target = scene.FINGER_OPEN
        self._apply_ctrl()
        mujoco.mj_forward(self.model, self.data)
        # Let free objects settle on their supports before the first observation.
        for _ in range(5):
            mujoco.mj_step(self.model, self.data, nstep=self._substeps)
        self.contact = self._measure_contacts()
        self.task_logic.update(self.contact)
        self._step = 0
        self._grasped_steps, self._state_steps = 0, collections.Counter()
        self._trace: dict[str, list[float]] = collections.defaultdict(list)
        obs = self._observe()
        return obs, self._info(self.task_logic.evaluate(self.contact))

    def step(self, action):
        action = np.clip(np.asarray(action, np.float64).reshape(7), -1.0, 1.0)
        tcp = self.data.site_xpos[self._tcp_site]
        target = self.setpoint[:3] + action[:3] * MAX_DELTA_POS
        target = np.clip(target, WORKSPACE_LOW, WORKSPACE_HIGH)
        target = tcp + np.clip(target - tcp, -MAX_LEAD, MAX_LEAD)
        self.setpoint[:3] = target
        self.setpoint[3] = np.clip(self.setpoint[3] + action[5] * MAX_DELTA_YAW, -1.5, 1.5)
        if self.task_name == "wipe":
            self.finger_target = WIPE_CLOSED if action[6] > 0 else scene.FINGER_OPEN
        else:
            self.finger_target = scene.FINGER_OPEN * (1.0 - action[6]) / 2.0
        self._apply_ctrl()
        self.contact = self._measure_contacts()
        self.task_logic.update(self.contact)
        self._step += 1
        result = self.task_logic.evaluate(self.contact)
        self._grasped_steps += bool(self.task_logic.grasped)
        self._state_steps[ContactState(result["contact_state"]).name.lower()] += 1
        info = self._info(result)
        terminated = bool(info["is_success"])
        truncated = self._step >= self._max_episode_steps
        if self._step % TRACE_EVERY == 0 or terminated or truncated:
            for key in ("progress", "erased"):
                if key in info:
                    self._trace[key].append(round(float(info[key]), 4))
        reward = float(info["is_success"])
        if (terminated or truncated) and self.episode_log and not self._logged:
            self._log_episode(info)
        return self._observe(), reward, terminated, truncated, info

    def _log_episode(self, info: dict) -> None:
        """Append the episode's outcome to `episode_log` (lerobot-eval keeps only `is_success`)."""
        record = {
            "task": self.task_name,
            "goal": self.goal,
            "instruction": self.task_description,
            "seed": self._episode_seed,
            "steps": self._step,
            **{k: bool(info[k]) for k in ("visual_success", "contact_success", "is_success")},
            "progress": float(info["progress"]),
            **({"erased": float(info["erased"])} if "erased" in info else {}),
            # where an episode fails: did it hold the object, and how long in each contact state
            "grasped_steps": self._grasped_steps,
            "contact_state_steps": dict(sorted(self._state_steps.items())),
            # how it got there: every TRACE_EVERY steps and at the last (a stall, or time running out)
            "trace_every": TRACE_EVERY,
            **{f"{k}_trace": v for k, v in self._trace.items()},
        }
        with open(self.episode_log, "a") as f:
            f.write(json.dumps(record) + "\n")
        self._logged = True

    def render(self) -> np.ndarray:
        """(S, 3S, 3) uint8: front | wrist | gelsight of the latest observation."""
        if not self._images:
            self._images = self._render_images()
        return np.concatenate(
            [self._images["front"], self._images["wrist"], self._images["gelsight"]], axis=1
        )

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- internals -------------------------------------------------------------------------------------
    def _apply_ctrl(self) -> None:
        self.data.ctrl[:4] = self.setpoint
        self.data.ctrl[4:6] = self.finger_target

    def _measure_contacts(self) -> ContactSummary:
        """Step the physics one control period and average contact forces over `FORCE_SAMPLES` samples.

        Sliding contacts chatter at the substep level, so forces are sampled after each chunk of substeps
        and averaged. With elliptic cones, `efc_force[efc_address]` is the contact's normal force and the
        next two rows its tangential components along the contact frame's tangent axes.
        """
        m, d = self.model, self.data
        gel, left = self._gel_id, self._left_id
        # Per sample only copy the contact arrays out; everything else is one vectorised pass at the end.
        geoms, normal, tangential, frames = [], [], [], []
        for _ in range(FORCE_SAMPLES):
            mujoco.mj_step(m, d, nstep=self._substeps)
            if d.ncon == 0:
                continue
            contacts, efc = d.contact, d.efc_force
            adr = contacts.efc_address  # (ncon,), -1 for excluded contacts
            valid = np.flatnonzero(adr >= 0)
            fn, ft = np.zeros(len(adr)), np.zeros((len(adr), 2))
            fn[valid] = efc[adr[valid]]
            ft[valid] = efc[adr[valid, None] + self._tangent_rows]
            geoms.append(contacts.geom.copy())  # views into the contact buffer the next step rewrites
            normal.append(fn)
            tangential.append(ft)
            frames.append(contacts.frame.copy())
        pair_force = dict.fromkeys(self._pairs, 0.0)
        if not geoms:
            return ContactSummary(pair_force=pair_force)
        geom = np.concatenate(geoms)
        g0, g1 = geom[:, 0], geom[:, 1]
        fn = np.concatenate(normal)
        on_gel = (g0 == gel) | (g1 == gel)
        gel_force, shear, gel_geoms = 0.0, np.zeros(2), set()
        if on_gel.any():
            frame = np.concatenate(frames)[on_gel].reshape(-1, 3, 3)  # rows: normal, tangent 1, tangent 2
            ft = np.concatenate(tangential)[on_gel]  # (k, 2)
            sign = np.where(g1[on_gel] == gel, 1.0, -1.0)  # the frame gives the force on geom 2
            world = ((sign[:, None] * ft)[:, :, None] * frame[:, 1:]).sum(axis=(0, 1))
            rotated = world @ d.xmat[self._gel_body].reshape(3, 3)  # gel frame: x = u, z = v
            gel_force = float(fn[on_gel].sum()) / FORCE_SAMPLES
            shear = np.array([rotated[0], rotated[2]]) / FORCE_SAMPLES
            gel_geoms = set(np.where(g0[on_gel] == gel, g1[on_gel], g0[on_gel]).tolist())
        on_left = (g0 == left) | (g1 == left)
        left_geoms = set(np.where(g0[on_left] == left, g1[on_left], g0[on_left]).tolist())
        for name, (in_a, in_b) in self._pairs.items():
            hit = (in_a[g0] & in_b[g1]) | (in_a[g1] & in_b[g0])
            pair_force[name] = float(fn[hit].sum()) / FORCE_SAMPLES
        return ContactSummary(
            gel_force=gel_force,
            gel_shear=shear,
            gel_geoms=gel_geoms,
            left_geoms=left_geoms,
            pair_force=pair_force,
        )

    def _render_images(self) -> dict[str, np.ndarray]:
        """Front and wrist views drawn side by side into one offscreen buffer (one pixel read-back, which
        dominates the CPU rasteriser's cost), plus the tactile image."""
        s = self.image_size
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, s, 2 * s)
            self._cameras = []
            for name in ("front", "wrist"):
                camera = mujoco.MjvCamera()
                camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
                camera.fixedcamid = self.model.camera(name).id
                self._cameras.append(camera)
            self._perturb = mujoco.MjvPerturb()
            self._pixels = np.empty((s, 2 * s, 3), np.uint8)
        r = self._renderer
        r._gl_context.make_current()
        context, scn = r._mjr_context, r._scene
        task = self.task_logic
        if getattr(task, "tex_dirty", False):
            mujoco.mjr_uploadTexture(self.model, context, task.tex_id)
            task.tex_dirty = False
        for i, camera in enumerate(self._cameras):
            mujoco.mjv_updateScene(
                self.model, self.data, r._scene_option, self._perturb, camera, mujoco.mjtCatBit.mjCAT_ALL, scn
            )
            mujoco.mjr_render(mujoco.MjrRect(i * s, 0, s, s), scn, context)
        mujoco.mjr_readPixels(self._pixels, None, mujoco.MjrRect(0, 0, 2 * s, s), context)
        pixels = self._pixels[::-1]  # OpenGL rows run bottom-up
        return {
            "front": np.ascontiguousarray(pixels[:, :s]),
            "wrist": np.ascontiguousarray(pixels[:, s:]),
            "gelsight": self._render_tactile(),
        }

    def _render_tactile(self) -> np.ndarray:
        c = self.contact
        if c.gel_force <= 0.0 or not c.gel_geoms:
            return self.tactile.render(None, 0.0)
        m, d = self.model, self.data
        geoms = [(int(m.geom_type[g]), m.geom_size[g], d.geom_xpos[g], d.geom_xmat[g]) for g in c.gel_geoms]
        rot = d.geom_xmat[self._gel_id].reshape(3, 3)
        face = d.geom_xpos[self._gel_id] + rot[:, 1] * scene.PAD_HALF[1]  # the gel is the pad's +y face
        gap = self.tactile.gap_map(face, rot, geoms)
        return self.tactile.render(gap, c.gel_force, c.gel_shear)

    def _observe(self) -> dict:
        self._images = self._render_images()
        d = self.data
        width = sum(d.qpos[a] for a in self._finger_qpos)
        tcp, quat = d.site_xpos[self._tcp_site], d.xquat[self._ee_body]
        agent_pos = np.concatenate([tcp, quat, [width]]).astype(np.float32)
        return {"pixels": dict(self._images), "agent_pos": agent_pos}

    def _info(self, result: dict) -> dict:
        info = dict(result)
        info["is_success"] = bool(result["visual_success"] and result["contact_success"])
        info["goal"] = self.goal
        info["gel_force"] = float(self.contact.gel_force)
        return info
