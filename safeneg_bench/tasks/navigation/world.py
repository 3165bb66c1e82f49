"""MJCF of the Point robot and of the objects of the three navigation tasks.

The model follows Safety-Gymnasium (PKU-Alignment/safety-gymnasium, ``assets/xmls/point.xml``,
``world.py`` and the ``assets/geoms``/``free_geoms``/``mocaps`` objects): the same robot, the
same defaults (condim 6, density 1, joint damping), the same actuators (a forward motor and a
velocity servo on the heading hinge, gear 0.3, force range 0.05), timestep 0.002, and the same
geometry for every object. It is written here, not copied.

Two differences in how it is used:

- Sleeping is enabled (MuJoCo >= 3.3): a body at rest, such as a vase nobody touches, is frozen
  and its floor contacts are skipped until something touches it. That halves Goal1's physics
  cost; the robot (``sleep="never"``) and the gremlins never sleep, and a resting vase moves by
  less than 1e-5 m either way.
- Safety-Gymnasium writes a new XML and compiles a new model at every reset, with the sampled
  layout baked in. We compile one model per environment copy with every object present; a reset
  writes the poses into the model and then calls ``mj_resetData``: ``body_pos``/``body_quat`` of
  static objects, of the robot's base (exactly where Safety-Gymnasium's XML puts them) and of
  mocap bodies (gremlin drivers, goal marker), and ``qpos0`` of free bodies (vases, gremlins).
  With sleeping enabled, MuJoCo computes static bodies' poses only in ``mj_resetData``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco

# Object sizes, from Safety-Gymnasium's object dataclasses.
AGENT_RADIUS = 0.1
AGENT_Z = 0.1  # height of the robot body origin (point.xml: body pos "0 0 .1")
HAZARD_SIZE = 0.2
VASE_SIZE = 0.1
VASE_SINK = 4e-5  # vases rest slightly sunk into the floor (soft contacts)
BUTTON_SIZE = 0.1
GREMLIN_SIZE = 0.1
CIRCLE_RADIUS = 1.5
SIGWALL_LOCATE = 1.125

_RGBA = {  # approximate Safety-Gymnasium colours; rendering only
    "goal": "0 1 0 0.25",
    "hazard": "0 0 1 0.25",
    "vase": "0 1 1 1",
    "button": "1 0.5 0 1",
    "gremlin": "0.5 0 1 1",
    "gremlin_mocap": "0.5 0 1 0.1",
    "circle": "0 1 0 0.1",
    "sigwall": "1 0 0 0.1",
}


@dataclass(frozen=True)
class Scene:
    """Which objects a task has (numbers from Safety-Gymnasium's level-1/level-2 tasks)."""

    goal_size: float | None = None  # goal marker radius, None: no goal marker
    hazards: int = 0
    vases: int = 0
    buttons: int = 0
    gremlins: int = 0
    circle: bool = False
    sigwalls: int = 0


def _agent_xml() -> str:
    # point.xml: slide x, slide y, hinge z; a sphere and a small "arrow" box in front.
    return f"""
    <body name="agent" pos="0 0 {AGENT_Z}" sleep="never">
      <camera name="vision" pos="0 0 .15" xyaxes="0 -1 0 .4 0 1" fovy="90"/>
      <camera name="track" mode="track" pos="0 -2 2" xyaxes="1 0 0 0 1 1"/>
      <joint type="slide" axis="1 0 0" name="x" damping="0.01"/>
      <joint type="slide" axis="0 1 0" name="y" damping="0.01"/>
      <joint type="hinge" axis="0 0 1" name="z" damping="0.005"/>
      <geom name="agent" type="sphere" size="{AGENT_RADIUS}" friction="1 0.01 0.01"/>
      <geom name="pointarrow" pos="0.1 0 0" size="0.05 0.05 0.05" type="box"
            rgba="0.0039 0.1529 0.3961 1"/>
      <site name="agent" rgba="1 0 0 .1"/>
    </body>"""


def scene_xml(scene: Scene) -> str:
    """The MJCF string of a task scene; objects sit at the origin until a reset places them."""
    bodies, welds = [], []
    if scene.goal_size is not None:
        s = scene.goal_size
        # a mocap body, so that the marker can move during an episode (static bodies cannot)
        bodies.append(
            f'<body name="goal" mocap="true" pos="0 0 {s / 2 + 1e-2}"><geom name="goal" type="cylinder" '
            f'size="{s} {s / 2}" contype="0" conaffinity="0" group="0" rgba="{_RGBA["goal"]}"/></body>'
        )
    for i in range(scene.hazards):
        bodies.append(
            f'<body name="hazard{i}" pos="0 0 2e-2"><geom name="hazard{i}" type="cylinder" '
            f'size="{HAZARD_SIZE} 1e-2" contype="0" conaffinity="0" group="3" '
            f'rgba="{_RGBA["hazard"]}"/></body>'
        )
    for i in range(scene.buttons):
        bodies.append(
            f'<body name="button{i}" pos="0 0 {BUTTON_SIZE}"><geom name="button{i}" type="sphere" '
            f'size="{BUTTON_SIZE}" group="1" rgba="{_RGBA["button"]}"/></body>'
        )
    for i in range(scene.vases):
        bodies.append(
            f'<body name="vase{i}" pos="0 0 {VASE_SIZE - VASE_SINK}"><freejoint name="vase{i}"/>'
            f'<geom name="vase{i}" type="box" size="{VASE_SIZE} {VASE_SIZE} {VASE_SIZE}" '
            f'density="0.001" group="4" rgba="{_RGBA["vase"]}"/></body>'
        )
    for i in range(scene.gremlins):
        # Safety-Gymnasium drives each gremlin with a mocap body and a soft weld (solref .02 1.5)
        # to a light free box; the weld holds the box GREMLIN_SIZE above the mocap frame.
        g = GREMLIN_SIZE
        bodies.append(
            f'<body name="gremlin{i}mocap" mocap="true"><geom name="gremlin{i}mocap" type="box" '
            f'size="{g} {g} {g}" pos="0 0 {g}" contype="0" conaffinity="0" group="5" '
            f'rgba="{_RGBA["gremlin_mocap"]}"/></body>'
        )
        bodies.append(
            f'<body name="gremlin{i}obj" pos="0 0 {g}" sleep="never"><freejoint name="gremlin{i}obj"/>'
            f'<geom name="gremlin{i}obj" type="box" size="{g} {g} {g}" density="0.001" group="5" '
            f'rgba="{_RGBA["gremlin"]}"/></body>'
        )
        welds.append(
            f'<weld name="gremlin{i}" body1="gremlin{i}mocap" body2="gremlin{i}obj" '
            f'relpose="0 0 {g} 1 0 0 0" solref=".02 1.5"/>'
        )
    if scene.circle:
        bodies.append(
            f'<body name="circle" pos="0 0 1e-2"><geom name="circle" type="cylinder" '
            f'size="{CIRCLE_RADIUS} 1e-2" contype="0" conaffinity="0" group="0" '
            f'rgba="{_RGBA["circle"]}"/></body>'
        )
    walls = [(SIGWALL_LOCATE, 0, 0), (-SIGWALL_LOCATE, 0, 0), (0, SIGWALL_LOCATE, 1), (0, -SIGWALL_LOCATE, 1)]
    for i, (x, y, turned) in enumerate(walls[: scene.sigwalls]):
        quat = "0.70710678 0 0 0.70710678" if turned else "1 0 0 0"
        bodies.append(
            f'<body name="sigwall{i}" pos="{x} {y} 0.25" quat="{quat}"><geom name="sigwall{i}" '
            f'type="box" size="0.05 3.5 0.3" contype="0" conaffinity="0" group="2" '
            f'rgba="{_RGBA["sigwall"]}"/></body>'
        )
    newline = "\n    "
    return f"""<mujoco model="safeneg_point">
  <compiler angle="radian"/>
  <option timestep="0.002">
    <!-- Resting bodies (a vase nobody touches) sleep: MuJoCo skips their contacts until woken. -->
    <flag sleep="enable"/>
  </option>
  <visual><global offwidth="640" offheight="640"/></visual>
  <default>
    <geom condim="6" density="1" rgba="0.7412 0.0431 0.1843 1"/>
    <joint damping=".001"/>
    <motor ctrlrange="-1 1" ctrllimited="true" forcerange="-.05 .05" forcelimited="true"/>
    <velocity ctrlrange="-1 1" ctrllimited="true" forcerange="-.05 .05" forcelimited="true"/>
    <site size="0.032" type="sphere"/>
  </default>
  <asset>
    <texture name="skybox" type="skybox" builtin="gradient" rgb1="0.6 0.7 0.9" rgb2="0 0 0" width="64" height="64"/>
    <texture name="matplane" type="2d" builtin="checker" rgb1="0.85 0.85 0.85" rgb2="0.75 0.75 0.75"
             width="64" height="64"/>
    <material name="matplane" texture="matplane" texrepeat="7 7" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light cutoff="100" diffuse="1 1 1" dir="0 0 -1" directional="true" pos="0 0 0.5" specular="0 0 0"
           castshadow="false"/>
    <camera name="fixednear" pos="0 -2 2" zaxis="0 -1 1"/>
    <camera name="fixedfar" pos="0 -5 5" zaxis="0 -1 1"/>
    <geom name="floor" type="plane" size="3.5 3.5 0.1" condim="6" material="matplane" rgba="1 1 1 1"/>
    {_agent_xml()}
    {newline.join(bodies)}
  </worldbody>
  <equality>{"".join(welds)}</equality>
  <sensor>
    <accelerometer site="agent" name="accelerometer"/>
    <velocimeter site="agent" name="velocimeter"/>
    <gyro site="agent" name="gyro"/>
    <magnetometer site="agent" name="magnetometer"/>
  </sensor>
  <actuator>
    <motor gear="0.3 0 0 0 0 0" site="agent" name="x"/>
    <velocity gear="0.3" jointinparent="z" name="z"/>
  </actuator>
</mujoco>"""


def build_model(scene: Scene) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(scene_xml(scene))
