"""MJCF builders for the three ViTaL simulation scenes.

World frame: the table top is z = 0, +x points away from the robot base, +y to the robot's left. "Left"
and "right" in goals and instructions are the robot's (and the front camera's) left and right; "top" holes
are the ones far from the robot (larger x).

The robot is a floating parallel-jaw gripper: position-actuated slide joints x, y, z and a yaw hinge (roll
and pitch are not simulated), two position-actuated fingers coupled by a joint equality, and a GelSight-like
gel pad on the right fingertip. The body origin of `ee` is the tool centre point between the pad centres.
Physics follows the measured settings in the project's simulation notes: 2 ms implicit-fast steps,
elliptic cones with impratio 10, stiff contact (solref 0.01 1, solimp 0.95 0.99 0.001). Rendering is kept
cheap for the CPU rasteriser: no shadows, no multisampling, headlight only, one texture (the board's), and
curved primitives tessellated coarsely (10 slices, 5 stacks: at 64-96 px the outlines move by under a
pixel, and the cup-and-dropper scene renders about 1.5x faster).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TIMESTEP = 0.002
SUBSTEPS = 20  # 25 Hz control
CONTROL_DT = TIMESTEP * SUBSTEPS

# Gripper geometry (m). Finger joint q is the distance of each pad's inner face from the centre line.
FINGER_OPEN = 0.045
PAD_HALF = (0.012, 0.003, 0.012)  # pad half sizes in the finger frame: (along x, thickness along y, along z)
FINGER_KP = 2000.0  # N/m per finger: pad force ~ FINGER_KP * (contact q - target q)
ARM_KP = 1000.0  # N/m: pressing 10 mm beyond contact gives ~10 N
YAW_KP = 40.0

# Wipe scene.
BOARD_HALF = (0.15, 0.22, 0.005)  # x, y, z half sizes; board top at z = 2 * BOARD_HALF[2]
BOARD_CENTER = (0.10, 0.0)
BOARD_TOP = 2 * BOARD_HALF[2]
BOARD_TEX = (96, 64)  # texture rows (along -y) x cols (along +x)
ERASER_HALF = (0.025, 0.0125, 0.015)
# Insertion scene.
PEG_RADIUS = 0.010
PEG_HALF_LENGTH = 0.035
HOLE_HALF = PEG_RADIUS + 0.0005  # square holes: 1 mm total clearance
FIXTURE_CENTER = (0.16, 0.0)
FIXTURE_HALF = (0.07, 0.11)
FIXTURE_HEIGHT = 0.04
HOLE_DEPTH = 0.03
HOLE_OFFSETS = (0.035, 0.06)  # (x, y) offsets of the four holes from the fixture centre
# Pipette scene.
CUP_RADIUS = 0.035
CUP_HEIGHT = 0.02
GOAL_CUPS = {"yellow": (0.18, 0.14), "blue": (0.18, -0.14)}
BULB_HALF = (0.011, 0.012, 0.014)
TUBE_RADIUS = 0.005
TUBE_HALF_LENGTH = 0.035


def _lookat_xyaxes(pos: tuple[float, float, float], target: tuple[float, float, float]) -> str:
    """MJCF `xyaxes` for a camera at `pos` looking at `target` with world +z up in the image."""
    forward = np.asarray(target, float) - np.asarray(pos, float)
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return " ".join(f"{v:.5f}" for v in (*right, *up))


def _fmt(values) -> str:
    return " ".join(f"{float(v):.5f}" for v in values)


def _robot_xml() -> str:
    px, py, pz = PAD_HALF
    link_z = 0.03
    wrist_pos = (-0.075, 0.0, 0.11)
    wrist = _lookat_xyaxes(wrist_pos, (0.05, 0.0, -0.05))
    return f"""
    <body name="ee" pos="0 0 0" gravcomp="1">
      <joint name="ee_x" type="slide" axis="1 0 0" range="-0.35 0.45" ref="0" damping="60" armature="0.5"/>
      <joint name="ee_y" type="slide" axis="0 1 0" range="-0.35 0.35" damping="60" armature="0.5"/>
      <joint name="ee_z" type="slide" axis="0 0 1" range="-0.05 0.40" damping="60" armature="0.5"/>
      <joint name="ee_yaw" type="hinge" axis="0 0 1" range="-1.6 1.6" damping="3" armature="0.02"/>
      <inertial pos="0 0 0.08" mass="1.0" diaginertia="0.004 0.004 0.004"/>
      <geom name="palm" type="box" pos="0 0 0.075" size="0.02 0.055 0.012" rgba="0.25 0.25 0.28 1"/>
      <geom name="wrist_mount" type="cylinder" pos="0 0 0.11" size="0.02 0.025" rgba="0.6 0.6 0.62 1"/>
      <camera name="wrist" pos="{_fmt(wrist_pos)}" xyaxes="{wrist}" fovy="70"/>
      <site name="tcp" pos="0 0 0" size="0.003" rgba="1 0 0 0"/>
      <body name="finger_left" pos="0 0 0" gravcomp="1">
        <joint name="finger_left" type="slide" axis="0 1 0" range="0 {FINGER_OPEN}" damping="20" armature="0.01"/>
        <inertial pos="0 0.006 0.03" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <geom name="pad_left" type="box" pos="0 {py} 0" size="{px} {py} {pz}" rgba="0.15 0.15 0.15 1"
              friction="1.5 0.01 0.001"/>
        <geom name="link_left" type="box" pos="0 0.006 {link_z + 0.006}" size="0.01 0.004 {link_z}"
              rgba="0.7 0.7 0.72 1" contype="0" conaffinity="0"/>
      </body>
      <body name="finger_right" pos="0 0 0" gravcomp="1">
        <joint name="finger_right" type="slide" axis="0 -1 0" range="0 {FINGER_OPEN}" damping="20" armature="0.01"/>
        <inertial pos="0 -0.006 0.03" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
        <geom name="gel" type="box" pos="0 {-py} 0" size="{px} {py} {pz}" rgba="0.8 0.8 0.85 1"
              friction="1.5 0.01 0.001"/>
        <site name="gel_face" pos="0 0 0" size="0.002" rgba="0 0 1 0"/>
        <geom name="link_right" type="box" pos="0 -0.006 {link_z + 0.006}" size="0.01 0.004 {link_z}"
              rgba="0.7 0.7 0.72 1" contype="0" conaffinity="0"/>
      </body>
    </body>"""


def _robot_actuators() -> str:
    return f"""
  <equality><joint joint1="finger_left" joint2="finger_right" polycoef="0 1 0 0 0"/></equality>
  <actuator>
    <position name="act_x" joint="ee_x" kp="{ARM_KP}" ctrlrange="-0.35 0.45" forcerange="-60 60"/>
    <position name="act_y" joint="ee_y" kp="{ARM_KP}" ctrlrange="-0.35 0.35" forcerange="-60 60"/>
    <position name="act_z" joint="ee_z" kp="{ARM_KP}" ctrlrange="-0.05 0.40" forcerange="-60 60"/>
    <position name="act_yaw" joint="ee_yaw" kp="{YAW_KP}" ctrlrange="-1.6 1.6"/>
    <position name="act_finger_left" joint="finger_left" kp="{FINGER_KP}" ctrlrange="0 {FINGER_OPEN}"/>
    <position name="act_finger_right" joint="finger_right" kp="{FINGER_KP}" ctrlrange="0 {FINGER_OPEN}"/>
  </actuator>"""


def _wrap(body: str, assets: str, image_size: int) -> str:
    front_pos = (-0.30, 0.0, 0.55)
    front = _lookat_xyaxes(front_pos, (0.12, 0.0, 0.0))
    offscreen = max(image_size, 64)
    return f"""<mujoco model="vital_sim">
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <quality shadowsize="0" offsamples="0" numslices="10" numstacks="5"/>
    <global offwidth="{3 * offscreen}" offheight="{offscreen}"/>
    <headlight ambient="0.4 0.4 0.4" diffuse="0.65 0.65 0.65" specular="0.05 0.05 0.05"/>
  </visual>
  <default>
    <geom solref="0.01 1" solimp="0.95 0.99 0.001" condim="4"/>
  </default>
  <asset>
    {assets}
  </asset>
  <worldbody>
    <geom name="table" type="box" pos="0.05 0 -0.02" size="0.5 0.5 0.02" rgba="0.52 0.43 0.34 1"/>
    <camera name="front" pos="{_fmt(front_pos)}" xyaxes="{front}" fovy="52"/>
    {_robot_xml()}
    {body}
  </worldbody>
  {_robot_actuators()}
</mujoco>"""


@dataclass(frozen=True)
class SceneSpec:
    """An MJCF string plus the gripper's home pose (x, y, z, yaw)."""

    xml: str
    home: tuple[float, float, float, float]


def wipe_scene(image_size: int) -> SceneSpec:
    """Whiteboard with black marks (left, +y) and orange marks (right, -y) drawn into a texture, and an
    eraser lying on the board's centre strip under the gripper."""
    rows, cols = BOARD_TEX
    bx, by, bz = BOARD_HALF
    ex, ey, ez = ERASER_HALF
    assets = f"""
    <texture name="board_tex" type="2d" builtin="flat" width="{cols}" height="{rows}" rgb1="1 1 1"/>
    <material name="board_mat" texture="board_tex" specular="0.1"/>"""
    body = f"""
    <geom name="board" type="box" pos="{BOARD_CENTER[0]} {BOARD_CENTER[1]} {bz}" size="{bx} {by} {bz}"
          material="board_mat" friction="0.4 0.005 0.0001"/>
    <body name="eraser" pos="0.04 0 {BOARD_TOP + ez}">
      <freejoint name="eraser"/>
      <geom name="eraser" type="box" size="{ex} {ey} {ez}" mass="0.06" rgba="0.08 0.08 0.1 1"
            friction="1.2 0.01 0.001"/>
      <geom name="eraser_felt" type="box" pos="0 0 {-ez + 0.002}" size="{ex + 0.0005} {ey + 0.0005} 0.002"
            rgba="0.55 0.55 0.6 1" contype="0" conaffinity="0"/>
    </body>"""
    home = (0.04, 0.0, BOARD_TOP + ez + 0.09, 0.0)
    return SceneSpec(_wrap(body, assets, image_size), home)


def _fixture_boxes() -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """Boxes (centre, half size) tiling the fixture top layer around four square holes."""
    cx, cy = FIXTURE_CENTER
    fx, fy = FIXTURE_HALF
    ox, oy = HOLE_OFFSETS
    s = HOLE_HALF
    xs = [cx - fx, cx - ox - s, cx - ox + s, cx + ox - s, cx + ox + s, cx + fx]
    ys = [cy - fy, cy - oy - s, cy - oy + s, cy + oy - s, cy + oy + s, cy + fy]
    top_z0, top_z1 = FIXTURE_HEIGHT - HOLE_DEPTH, FIXTURE_HEIGHT
    boxes = []
    for i in range(5):
        x0, x1 = xs[i], xs[i + 1]
        if i % 2 == 0:  # a full-width strip with no hole
            spans = [(ys[0], ys[5])]
        else:  # strip that contains two holes: solid between them and at the ends
            spans = [(ys[0], ys[1]), (ys[2], ys[3]), (ys[4], ys[5])]
        for y0, y1 in spans:
            center = ((x0 + x1) / 2, (y0 + y1) / 2, (top_z0 + top_z1) / 2)
            half = ((x1 - x0) / 2, (y1 - y0) / 2, (top_z1 - top_z0) / 2)
            boxes.append((center, half))
    base_h = (FIXTURE_HEIGHT - HOLE_DEPTH) / 2
    boxes.append(((cx, cy, base_h), (fx, fy, base_h)))
    return boxes


def hole_centers() -> dict[str, tuple[float, float]]:
    """xy centres of the fixture holes keyed by `top_left`, `top_right`, `bottom_left`, `bottom_right`."""
    cx, cy = FIXTURE_CENTER
    ox, oy = HOLE_OFFSETS
    return {
        "top_left": (cx + ox, cy + oy),
        "top_right": (cx + ox, cy - oy),
        "bottom_left": (cx - ox, cy + oy),
        "bottom_right": (cx - ox, cy - oy),
    }


def insertion_scene(image_size: int) -> SceneSpec:
    """A white four-hole fixture (square holes, 1 mm clearance) and a purple cylindrical peg standing in a
    start region between the robot and the fixture."""
    geoms = "\n".join(
        f'    <geom name="fixture_{i}" type="box" pos="{_fmt(c)}" size="{_fmt(h)}" rgba="0.93 0.93 0.9 1"'
        ' friction="0.6 0.005 0.0001"/>'
        for i, (c, h) in enumerate(_fixture_boxes())
    )
    marks = "\n".join(
        f'    <geom name="hole_mark_{name}" type="box" pos="{x:.5f} {y:.5f} {FIXTURE_HEIGHT - HOLE_DEPTH + 0.0005:.5f}"'
        f' size="{HOLE_HALF:.5f} {HOLE_HALF:.5f} 0.0005" rgba="0.2 0.2 0.22 1" contype="0" conaffinity="0"/>'
        for name, (x, y) in hole_centers().items()
    )
    body = f"""
{geoms}
{marks}
    <body name="peg" pos="-0.1 0 {PEG_HALF_LENGTH}">
      <freejoint name="peg"/>
      <geom name="peg" type="cylinder" size="{PEG_RADIUS} {PEG_HALF_LENGTH}" mass="0.04" rgba="0.5 0.2 0.75 1"
            friction="1.0 0.01 0.001"/>
    </body>"""
    home = (-0.10, 0.0, 0.16, 0.0)
    return SceneSpec(_wrap(body, "", image_size), home)


def pipette_scene(image_size: int) -> SceneSpec:
    """Yellow and blue target cups at fixed places, a red source cup whose position is randomised, and a
    dropper (rubber bulb, glass tube with a liquid column) standing on the red cup."""
    cups = []
    for name, (x, y), rgba in (
        ("yellow", GOAL_CUPS["yellow"], "0.95 0.8 0.1 1"),
        ("blue", GOAL_CUPS["blue"], "0.15 0.35 0.9 1"),
    ):
        cups.append(
            f'    <geom name="cup_{name}" type="cylinder" pos="{x} {y} {CUP_HEIGHT / 2}"'
            f' size="{CUP_RADIUS} {CUP_HEIGHT / 2}" rgba="{rgba}"/>\n'
            f'    <geom name="cup_{name}_liquid" type="cylinder" pos="{x} {y} {CUP_HEIGHT + 0.0005}"'
            f' size="0.001 0.0005" rgba="0.35 0.75 0.95 1" contype="0" conaffinity="0"/>'
        )
    bx, by, bz = BULB_HALF
    body = f"""
{chr(10).join(cups)}
    <body name="red_cup" mocap="true" pos="-0.08 0 {CUP_HEIGHT / 2}">
      <geom name="cup_red" type="cylinder" size="{CUP_RADIUS} {CUP_HEIGHT / 2}" rgba="0.85 0.15 0.12 1"/>
    </body>
    <body name="dropper" pos="-0.08 0 {CUP_HEIGHT + 2 * TUBE_HALF_LENGTH + bz}">
      <freejoint name="dropper"/>
      <geom name="bulb" type="box" size="{bx} {by} {bz}" mass="0.02" rgba="0.85 0.3 0.2 1"
            friction="1.2 0.01 0.001"/>
      <geom name="tube" type="cylinder" pos="0 0 {-bz - TUBE_HALF_LENGTH}" size="{TUBE_RADIUS} {TUBE_HALF_LENGTH}"
            mass="0.01" rgba="0.85 0.9 0.95 0.6"/>
      <geom name="tube_foot" type="box" pos="0 0 {-bz - 2 * TUBE_HALF_LENGTH + 0.002}" size="0.012 0.012 0.002"
            mass="0.01" rgba="0.85 0.9 0.95 0.6"/>
      <geom name="dropper_liquid" type="cylinder" pos="0 0 {-bz - TUBE_HALF_LENGTH}"
            size="{TUBE_RADIUS * 0.7} {TUBE_HALF_LENGTH * 0.8}" rgba="0.35 0.75 0.95 1" contype="0" conaffinity="0"/>
      <site name="tip" pos="0 0 {-bz - 2 * TUBE_HALF_LENGTH}" size="0.002"/>
    </body>"""
    home = (-0.08, 0.0, CUP_HEIGHT + 2 * TUBE_HALF_LENGTH + 2 * bz + 0.08, 0.0)
    return SceneSpec(_wrap(body, "", image_size), home)


SCENES = {"wipe": wipe_scene, "insertion": insertion_scene, "pipette": pipette_scene}
