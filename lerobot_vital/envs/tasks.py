"""Task logic for the three ViTaL simulation tasks: randomisation, contact mechanics on top of MuJoCo
(erasing, insertion, liquid release), success as defined in App. A of the paper, contact labels and
progress.

Each task object is owned by one `VitalSimEnv` and reads its MuJoCo model/data and the substep-averaged
contact summary (`ContactSummary`) that the env computes every control step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np

from lerobot_vital.envs import scene

if TYPE_CHECKING:
    import mujoco

TASKS = ("wipe", "insertion", "pipette")
GOALS = {"wipe": ("orange", "black"), "insertion": ("left", "right"), "pipette": ("yellow", "blue")}
INSTRUCTIONS = {
    ("wipe", "orange"): "wipe the orange marks",
    ("wipe", "black"): "wipe the black marks",
    ("insertion", "left"): "the robot inserts the purple peg into the top left corner of the tabletop",
    ("insertion", "right"): "the robot inserts the purple peg into the top right corner of the tabletop",
    ("pipette", "yellow"): "transfer the liquid to the yellow cup and return",
    ("pipette", "blue"): "transfer the liquid to the blue cup and return",
}
DEFAULT_EPISODE_LENGTH = {"wipe": 150, "insertion": 150, "pipette": 240}


class ContactState(IntEnum):
    """Per-frame contact label (`info["contact_state"]`, dataset `label.contact_state`).

    wipe: NO_CONTACT / LIGHT (below the erase threshold) / FIRM / EXCESSIVE / SLIPPING (eraser moves in the
    grasp). insertion: NO_CONTACT (peg not touched) / HOLDING / ALIGNED (peg inside a hole) / JAMMED (peg
    pushed on the fixture outside a hole) / SLIPPING. pipette: NO_CONTACT / HOLDING (light grasp) /
    SQUEEZING (releasing liquid) / EXCESSIVE (squeezing so hard it splashes) / SLIPPING.
    """

    NO_CONTACT = 0
    LIGHT = 1
    FIRM = 2
    EXCESSIVE = 3
    SLIPPING = 4
    ALIGNED = 5
    JAMMED = 6
    SQUEEZING = 7
    HOLDING = 8


@dataclass
class ContactSummary:
    """Contact quantities averaged over the control step's force samples.

    gel_force: normal force on the gel pad (N). gel_shear: tangential force on the gel in the image's
    (u, v) axes (N). gel_geoms / left_geoms: geom ids touching the gel / the left pad. pair_force: normal
    force (N) per named geom-pair group of the task.
    """

    gel_force: float = 0.0
    gel_shear: np.ndarray = field(default_factory=lambda: np.zeros(2))
    gel_geoms: set[int] = field(default_factory=set)
    left_geoms: set[int] = field(default_factory=set)
    pair_force: dict[str, float] = field(default_factory=dict)


def _yaw_of(quat_wxyz: np.ndarray) -> float:
    w, x, y, z = quat_wxyz
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _quat_yaw(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


class SimTask:
    """Base class: one task's scene, randomisation, mechanics and success."""

    name: str = ""
    #: geom-name groups whose mutual normal force the env measures: {pair name: (names a, names b)}
    force_pairs: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {}
    #: geom names of the manipulated object (for grasp and slip detection)
    object_geoms: tuple[str, ...] = ()
    object_body: str = ""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, home: tuple[float, float, float, float]):
        import mujoco

        self.model, self.data, self.home = model, data, home
        self._mj = mujoco
        self.object_geom_ids = {model.geom(n).id for n in self.object_geoms}
        self._object_body_id = model.body(self.object_body).id if self.object_body else -1
        self._tcp_site = model.site("tcp").id
        self.goal = GOALS[self.name][0]
        self._rel_pose: np.ndarray | None = None
        self.slipping = False
        self.grasped = False

    # --- lifecycle -------------------------------------------------------------------------------------
    def reset(self, goal: str, rng: np.random.Generator) -> None:
        """Randomise the scene for a new episode with the commanded `goal`."""
        self.goal = goal
        self._rel_pose = None
        self.slipping = False
        self.grasped = False

    def update(self, contact: ContactSummary) -> None:
        """Advance task mechanics after a control step (grasp/slip bookkeeping in the base class)."""
        self.grasped = bool(self.object_geom_ids & contact.gel_geoms) and bool(
            self.object_geom_ids & contact.left_geoms
        )
        rel = self._object_in_tcp()
        self.slipping = False
        if self.grasped and self._rel_pose is not None:
            self.slipping = bool(np.linalg.norm(rel - self._rel_pose) > 0.002)
        self._rel_pose = rel if self.grasped else None

    def evaluate(self, contact: ContactSummary) -> dict:
        """`visual_success`, `contact_success`, `contact_state`, `progress` for the current state."""
        raise NotImplementedError

    @property
    def instruction(self) -> str:
        return INSTRUCTIONS[(self.name, self.goal)]

    # --- helpers ---------------------------------------------------------------------------------------
    def object_pos(self) -> np.ndarray:
        return self.data.xpos[self._object_body_id].copy()

    def object_yaw(self) -> float:
        return _yaw_of(self.data.xquat[self._object_body_id])

    def _object_in_tcp(self) -> np.ndarray:
        d, site = self.data, self._tcp_site
        return d.site_xmat[site].reshape(3, 3).T @ (self.object_pos() - d.site_xpos[site])

    def _set_free_body(self, joint: str, pos: np.ndarray, yaw: float) -> None:
        adr = self.model.joint(joint).qposadr[0]
        self.data.qpos[adr : adr + 3] = pos
        self.data.qpos[adr + 3 : adr + 7] = _quat_yaw(yaw)
        vadr = self.model.joint(joint).dofadr[0]
        self.data.qvel[vadr : vadr + 6] = 0.0


class WipeTask(SimTask):
    """Hold an eraser and wipe the commanded marks; ink drops under the eraser in proportion to the
    board force above `ERASE_THRESHOLD`.

    visual success: the first board region the eraser touches is the commanded one. contact success: the
    marks of either region are (almost) completely wiped (>= `CLEAN_FRACTION` of their ink removed).
    progress, by stage as a progress reward model sees the task: `HOLD_WEIGHT` while the eraser is held,
    `REACH_WEIGHT` for bringing it from its start to the commanded region, the rest for erasing that
    region's marks (1 once `CLEAN_FRACTION` of them are gone). `erased` is that last share alone.
    """

    name = "wipe"
    force_pairs = {"board": (("eraser",), ("board",))}
    object_geoms = ("eraser",)
    object_body = "eraser"
    CONTACT_FORCE = 1.0  # N: above the eraser's own weight
    ERASE_THRESHOLD = 3.0  # N
    ERASE_RATE = 0.15  # ink removed per step per newton above threshold
    EXCESSIVE_FORCE = 20.0  # N
    CLEAN_FRACTION = 0.95
    REGION_Y = (0.06, 0.19)  # |y| range of each mark region
    REGION_X = (0.03, 0.17)
    SIDE_OF_GOAL = {"black": 1, "orange": -1}  # sign of y
    HOLD_WEIGHT = 0.1  # progress while the eraser is held
    REACH_WEIGHT = 0.2  # progress for carrying it to the commanded region (the rest: erasing)

    def __init__(self, model, data, home):
        super().__init__(model, data, home)
        rows, cols = scene.BOARD_TEX
        bx, by, _ = scene.BOARD_HALF
        cx, cy = scene.BOARD_CENTER
        self.cell_x = cx - bx + (np.arange(cols) + 0.5) / cols * 2 * bx  # (cols,)
        self.cell_y = cy + by - (np.arange(rows) + 0.5) / rows * 2 * by  # (rows,) texture row 0 is +y
        self.cells = np.stack(np.meshgrid(self.cell_x, self.cell_y), axis=-1).reshape(-1, 2)  # (rows*cols, 2)
        self.ink = np.zeros((2, rows * cols), np.float32)  # [black (+y), orange (-y)]
        self.initial_ink = np.ones(2, np.float32)
        self.initial_ink_map = self.ink.copy()  # (2, cells) the marks as drawn at reset
        tex_id = model.texture("board_tex").id
        adr = model.tex_adr[tex_id]
        self.tex_id = tex_id
        self.tex = model.tex_data[adr : adr + rows * cols * 3].reshape(rows * cols, 3)
        self.tex_dirty = True
        self.first_side = 0  # +1 black region, -1 orange region, 0 not yet
        self.start_distance = 1.0  # eraser start to the commanded region, set by reset()
        self.ink_colors = np.array([[20, 20, 24], [255, 120, 10]], np.float32)

    def reset(self, goal, rng):
        super().reset(goal, rng)
        self.first_side = 0
        self.ink[:] = 0.0
        for side_index, sign in enumerate((1, -1)):
            self.ink[side_index] = self._draw_marks(rng, sign)
        self.initial_ink_map = self.ink.copy()
        self.initial_ink = self.initial_ink_map.sum(axis=1)
        self._update_texture()
        ez = scene.ERASER_HALF[2]
        pos = np.array(
            [
                self.home[0] + rng.uniform(-0.01, 0.01),
                self.home[1] + rng.uniform(-0.01, 0.01),
                scene.BOARD_TOP + ez,
            ]
        )
        self._set_free_body("eraser", pos, rng.uniform(-0.2, 0.2))
        self.start_distance = max(self.distance_to_region(pos[:2], goal), 1e-3)

    def distance_to_region(self, xy: np.ndarray, goal: str) -> float:
        """Distance (m) from `xy` to the rectangle of `goal`'s mark region (0 inside it)."""
        sign = self.SIDE_OF_GOAL[goal]
        lo_y, hi_y = sorted((sign * self.REGION_Y[0], sign * self.REGION_Y[1]))
        dx = max(self.REGION_X[0] - xy[0], 0.0, xy[0] - self.REGION_X[1])
        dy = max(lo_y - xy[1], 0.0, xy[1] - hi_y)
        return float(np.hypot(dx, dy))

    def _draw_marks(self, rng: np.random.Generator, sign: int) -> np.ndarray:
        """Three glyph-like marks (2-3 thick strokes each) at random places in the region of side `sign`."""
        ink = np.zeros(len(self.cells), np.float32)
        y0, y1 = self.REGION_Y
        x0, x1 = self.REGION_X
        for _ in range(3):
            center = np.array([rng.uniform(x0 + 0.03, x1 - 0.03), sign * rng.uniform(y0 + 0.025, y1 - 0.025)])
            points = center + rng.uniform(-0.018, 0.018, size=(rng.integers(3, 5), 2))
            for a, b in zip(points[:-1], points[1:], strict=True):
                ab = b - a
                t = np.clip(((self.cells - a) @ ab) / max(ab @ ab, 1e-9), 0.0, 1.0)
                dist = np.linalg.norm(self.cells - (a + t[:, None] * ab), axis=-1)
                ink = np.maximum(ink, np.clip((0.006 - dist) / 0.002, 0.0, 1.0))
        return ink

    def _update_texture(self, cells: np.ndarray | slice = slice(None)) -> None:
        """Repaint the board texels of `cells` (indices or a mask) from the ink levels."""
        black, orange = self.ink[0, cells][:, None], self.ink[1, cells][:, None]
        rgb = 255.0 * (1.0 - black - orange) + black * self.ink_colors[0] + orange * self.ink_colors[1]
        self.tex[cells] = np.clip(rgb, 0, 255).astype(np.uint8)
        self.tex_dirty = True

    def board_side(self, y: float) -> int:
        return 1 if y > self.REGION_Y[0] - 0.01 else (-1 if y < -self.REGION_Y[0] + 0.01 else 0)

    def update(self, contact):
        super().update(contact)
        force = contact.pair_force["board"]
        pos = self.object_pos()
        if force > self.CONTACT_FORCE and self.first_side == 0:
            self.first_side = self.board_side(pos[1])
        if force > self.ERASE_THRESHOLD:
            under = self.cells_under_eraser()
            if len(under) and self.ink[:, under].any():
                drop = self.ERASE_RATE * (force - self.ERASE_THRESHOLD)
                self.ink[:, under] = np.maximum(self.ink[:, under] - drop, 0.0)
                self._update_texture(under)

    def cells_under_eraser(self) -> np.ndarray:
        """Indices of the board cells under the eraser's footprint (its pose now, whatever its height)."""
        pos, yaw = self.object_pos(), self.object_yaw()
        rel = self.cells - pos[:2]
        c, s = np.cos(yaw), np.sin(yaw)
        u, v = rel[:, 0] * c + rel[:, 1] * s, -rel[:, 0] * s + rel[:, 1] * c
        return np.flatnonzero((np.abs(u) < scene.ERASER_HALF[0]) & (np.abs(v) < scene.ERASER_HALF[1]))

    def marks_centroid(self, side_index: int) -> np.ndarray:
        """(x, y) in m: the ink-weighted centre of the marks of side ``side_index`` (0 black, 1 orange) as
        drawn at reset."""
        ink = self.initial_ink_map[side_index]
        return (ink @ self.cells) / max(float(ink.sum()), 1e-9)

    def erased_fraction(self) -> np.ndarray:
        """(2,) fraction of ink removed in [black region, orange region]."""
        return 1.0 - self.ink.sum(axis=1) / np.maximum(self.initial_ink, 1e-6)

    def evaluate(self, contact):
        erased = self.erased_fraction()
        goal_index = 0 if self.goal == "black" else 1
        force = contact.pair_force["board"]
        if self.slipping:
            state = ContactState.SLIPPING
        elif force < self.CONTACT_FORCE:
            state = ContactState.NO_CONTACT
        elif force < self.ERASE_THRESHOLD:
            state = ContactState.LIGHT
        elif force < self.EXCESSIVE_FORCE:
            state = ContactState.FIRM
        else:
            state = ContactState.EXCESSIVE
        erase = float(np.clip(erased[goal_index] / self.CLEAN_FRACTION, 0.0, 1.0))
        distance = self.distance_to_region(self.object_pos()[:2], self.goal)
        reach = 1.0 - min(distance / self.start_distance, 1.0)
        progress = self.HOLD_WEIGHT * self.grasped + self.REACH_WEIGHT * reach
        progress = 1.0 if erase >= 1.0 else progress + (1.0 - self.HOLD_WEIGHT - self.REACH_WEIGHT) * erase
        return {
            "visual_success": self.first_side == self.SIDE_OF_GOAL[self.goal],
            "contact_success": bool(erased.max() >= self.CLEAN_FRACTION),
            "contact_state": int(state),
            "progress": float(progress),
            "erased": erase,
            "erased_fraction": erased.astype(np.float32),
        }


class InsertionTask(SimTask):
    """Grasp the peg and insert it into the commanded top hole (1 mm total clearance).

    visual success: the first top hole the lifted peg comes near is the commanded one. contact success:
    the peg is inserted (>= `INSERT_DEPTH` deep) into any hole. `goal_offset` (m): the lateral distance of
    the peg's bottom from the commanded hole's centre (held or not), the alignment the clearance asks for.
    """

    name = "insertion"
    force_pairs = {"fixture": (("peg",), tuple(f"fixture_{i}" for i in range(10)))}
    object_geoms = ("peg",)
    object_body = "peg"
    INSERT_DEPTH = 0.015
    ALIGN_TOLERANCE = 0.0015  # m: lateral peg-hole offset still counted as aligned (clearance + tilt)
    NEAR_RADIUS = 0.03
    GOAL_HOLE = {"left": "top_left", "right": "top_right"}

    def __init__(self, model, data, home):
        super().__init__(model, data, home)
        self.holes = {k: np.array(v) for k, v in scene.hole_centers().items()}
        self.first_hole: str | None = None
        self.start_distance = 1.0
        self.inserted_hole: str | None = None

    def reset(self, goal, rng):
        super().reset(goal, rng)
        self.first_hole = None
        self.inserted_hole = None
        pos = np.array([rng.uniform(-0.175, -0.025), rng.uniform(-0.075, 0.075), scene.PEG_HALF_LENGTH])
        self._set_free_body("peg", pos, 0.0)
        self.start_distance = float(np.linalg.norm(pos[:2] - self.holes[self.GOAL_HOLE[goal]]))

    def peg_bottom(self) -> np.ndarray:
        body = self.data.body("peg")
        return body.xpos - scene.PEG_HALF_LENGTH * body.xmat.reshape(3, 3)[:, 2]

    def hole_under_peg(self) -> tuple[str | None, float]:
        """(hole name the peg axis is inside, depth of the peg bottom below the fixture top)."""
        bottom = self.peg_bottom()
        for name, center in self.holes.items():
            if np.all(np.abs(bottom[:2] - center) < scene.HOLE_HALF):
                return name, float(scene.FIXTURE_HEIGHT - bottom[2])
        return None, 0.0

    def is_aligned(self) -> bool:
        """Peg axis within `ALIGN_TOLERANCE` of a hole centre and its bottom below the fixture top."""
        bottom = self.peg_bottom()
        if bottom[2] >= scene.FIXTURE_HEIGHT:
            return False
        return any(np.linalg.norm(bottom[:2] - c) < self.ALIGN_TOLERANCE for c in self.holes.values())

    def update(self, contact):
        super().update(contact)
        bottom = self.peg_bottom()
        if self.first_hole is None and bottom[2] > scene.FIXTURE_HEIGHT - 0.005:
            for name in ("top_left", "top_right"):
                if np.linalg.norm(bottom[:2] - self.holes[name]) < self.NEAR_RADIUS:
                    self.first_hole = name
        hole, depth = self.hole_under_peg()
        if hole is not None and depth >= self.INSERT_DEPTH:
            self.inserted_hole = hole

    def evaluate(self, contact):
        goal_hole = self.GOAL_HOLE[self.goal]
        hole, depth = self.hole_under_peg()
        touching = bool(self.object_geom_ids & contact.gel_geoms)
        if self.slipping:
            state = ContactState.SLIPPING
        elif self.is_aligned():
            state = ContactState.ALIGNED
        elif contact.pair_force["fixture"] > 1.0:
            state = ContactState.JAMMED
        elif touching:
            state = ContactState.HOLDING
        else:
            state = ContactState.NO_CONTACT
        bottom = self.peg_bottom()
        offset = float(np.linalg.norm(bottom[:2] - self.holes[goal_hole]))
        approach = 1.0 - min(offset / self.start_distance, 1.0)
        depth_goal = depth if hole == goal_hole else 0.0
        progress = 0.7 * approach + 0.3 * min(depth_goal / self.INSERT_DEPTH, 1.0)
        if self.inserted_hole == goal_hole:
            progress = 1.0
        return {
            "visual_success": self.first_hole == goal_hole,
            "contact_success": self.inserted_hole is not None,
            "contact_state": int(state),
            "progress": float(np.clip(progress, 0.0, 1.0)),
            "goal_offset": offset,
        }


class PipetteTask(SimTask):
    """Grasp the dropper, squeeze it over the commanded cup, return it to the red cup.

    Liquid leaves the dropper while the pad force exceeds `RELEASE_FORCE`, at a rate proportional to the
    excess; it lands in the cup under the tip or is spilled, and above `SPLASH_FORCE` half of it splashes.
    visual success: the first coloured cup visited is the commanded one and the dropper is back on the red
    cup. contact success: >= `TRANSFER_FRACTION` of the liquid went into the yellow or blue cup and at most
    `SPILL_TOLERANCE` of it was spilled. progress: half for the transfer (`REACH_WEIGHT` of it for bringing
    the tip of the held dropper to the commanded cup, the rest for filling it), half for bringing the dropper
    back; carrying earns progress only while the dropper is grasped.
    """

    name = "pipette"
    force_pairs = {}
    object_geoms = ("bulb",)
    object_body = "dropper"
    RELEASE_FORCE = 8.0  # N
    SPLASH_FORCE = 18.0  # N
    FLOW_RATE = 0.02  # volume per step per newton above RELEASE_FORCE
    TRANSFER_FRACTION = 0.9
    SPILL_TOLERANCE = 0.05
    CUP_REACH = scene.CUP_RADIUS + 0.02
    REACH_WEIGHT = 0.75  # share of the transfer stage's progress earned by reaching the commanded cup

    def __init__(self, model, data, home):
        super().__init__(model, data, home)
        self.cups = {k: np.array(v) for k, v in scene.GOAL_CUPS.items()}
        self.red_mocap = model.body("red_cup").mocapid[0]
        self.liquid_geom = model.geom("dropper_liquid").id
        self.liquid_size = model.geom_size[self.liquid_geom].copy()
        self.liquid_pos = model.geom_pos[self.liquid_geom].copy()
        self.cup_liquid_geoms = {k: model.geom(f"cup_{k}_liquid").id for k in self.cups}
        self.volume = 1.0
        self.remaining = 1.0
        self.received = {"yellow": 0.0, "blue": 0.0, "red": 0.0}
        self.spilled = 0.0
        self.first_cup: str | None = None
        self.lifted = False
        self.start_distance = 1.0

    def red_cup(self) -> np.ndarray:
        return self.data.mocap_pos[self.red_mocap][:2].copy()

    def tip(self) -> np.ndarray:
        return self.data.site("tip").xpos.copy()

    def reset(self, goal, rng):
        super().reset(goal, rng)
        red = np.array([rng.uniform(-0.12, -0.04), rng.uniform(-0.05, 0.05)])
        self.data.mocap_pos[self.red_mocap] = [red[0], red[1], scene.CUP_HEIGHT / 2]
        z = scene.CUP_HEIGHT + 2 * scene.TUBE_HALF_LENGTH + scene.BULB_HALF[2]
        self._set_free_body("dropper", np.array([red[0], red[1], z]), 0.0)
        self.volume = self.remaining = float(rng.uniform(0.5, 1.0))
        self.received = {"yellow": 0.0, "blue": 0.0, "red": 0.0}
        self.spilled = 0.0
        self.first_cup = None
        self.lifted = False
        self.start_distance = float(np.linalg.norm(red - self.cups[goal]))
        self._update_liquid_geoms()

    def _update_liquid_geoms(self) -> None:
        size = self.liquid_size.copy()
        size[1] = max(self.liquid_size[1] * self.remaining, 1e-4)
        self.model.geom_size[self.liquid_geom] = size
        pos = self.liquid_pos.copy()
        pos[2] = self.liquid_pos[2] - self.liquid_size[1] + size[1]
        self.model.geom_pos[self.liquid_geom] = pos
        for name, gid in self.cup_liquid_geoms.items():
            level = self.received[name]
            self.model.geom_size[gid] = [
                1e-3 + (scene.CUP_RADIUS - 0.004) * min(level / 0.5, 1.0) ** 0.5,
                5e-4,
                0,
            ]

    def returned(self, contact: ContactSummary) -> bool:
        """Dropper standing (upright, released) on the red cup."""
        foot = self.tip()
        upright = self.data.body("dropper").xmat.reshape(3, 3)[2, 2] > 0.94
        on_cup = np.linalg.norm(foot[:2] - self.red_cup()) < scene.CUP_RADIUS - 0.008
        return bool(upright and on_cup and foot[2] < scene.CUP_HEIGHT + 0.006 and contact.gel_force < 0.5)

    def update(self, contact):
        super().update(contact)
        tip = self.tip()
        if tip[2] > scene.CUP_HEIGHT + 0.03:
            self.lifted = True
        if self.lifted and self.first_cup is None:
            for name, center in self.cups.items():
                if np.linalg.norm(tip[:2] - center) < self.CUP_REACH:
                    self.first_cup = name
        force = contact.gel_force if self.grasped else 0.0
        if force > self.RELEASE_FORCE and self.remaining > 0.0:
            flow = min(self.FLOW_RATE * (force - self.RELEASE_FORCE), self.remaining)
            self.remaining -= flow
            splash = 0.5 * flow if force > self.SPLASH_FORCE else 0.0
            self.spilled += splash
            target = None
            if tip[2] < scene.CUP_HEIGHT + 0.08:
                for name, center in (*self.cups.items(), ("red", self.red_cup())):
                    if np.linalg.norm(tip[:2] - center) < scene.CUP_RADIUS:
                        target = name
            if target is None:
                self.spilled += flow - splash
            else:
                self.received[target] += flow - splash
            self._update_liquid_geoms()

    def evaluate(self, contact):
        force = contact.gel_force
        touching = bool(self.object_geom_ids & contact.gel_geoms)
        if self.slipping:
            state = ContactState.SLIPPING
        elif not touching or force < 0.3:
            state = ContactState.NO_CONTACT
        elif force < self.RELEASE_FORCE:
            state = ContactState.HOLDING
        elif force < self.SPLASH_FORCE:
            state = ContactState.SQUEEZING
        else:
            state = ContactState.EXCESSIVE
        returned = self.returned(contact)
        transferred = self.received["yellow"] + self.received["blue"]
        contact_success = transferred >= self.TRANSFER_FRACTION * self.volume and (
            self.spilled <= self.SPILL_TOLERANCE * self.volume
        )
        goal_fill = min(self.received[self.goal] / (self.TRANSFER_FRACTION * self.volume), 1.0)
        # The transfer stage rises as the held dropper's tip nears the commanded cup (REACH_WEIGHT there,
        # above the phase threshold 0.7, so "grasp heavily" starts on arrival, before the squeeze) and ends
        # with the fill. Carrying counts only while the dropper is held: one dropped by the cup has brought
        # nothing there (nor one dropped on the way back).
        reach_dist = max(np.linalg.norm(self.tip()[:2] - self.cups[self.goal]) - self.CUP_REACH, 0.0)
        reach = 1.0 - min(reach_dist / max(self.start_distance - self.CUP_REACH, 1e-6), 1.0)
        reach *= self.grasped
        transfer = (
            1.0 if goal_fill >= 1.0 else self.REACH_WEIGHT * reach + (1.0 - self.REACH_WEIGHT) * goal_fill
        )
        back = 0.0
        if goal_fill >= 1.0:
            dist = np.linalg.norm(self.tip()[:2] - self.red_cup())
            back = 1.0 if returned else 0.8 * (1.0 - min(dist / 0.3, 1.0)) * self.grasped
        return {
            "visual_success": bool(self.first_cup == self.goal and returned),
            "contact_success": bool(contact_success),
            "contact_state": int(state),
            "progress": float(0.5 * transfer + 0.5 * back),
            "transferred": float(transferred),
            "spilled": float(self.spilled),
        }


TASK_CLASSES: dict[str, type[SimTask]] = {
    "wipe": WipeTask,
    "insertion": InsertionTask,
    "pipette": PipetteTask,
}
