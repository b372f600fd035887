"""The MJCF of one episode's table: a capsule WidowX-250s, the task's places and its objects.

Built as a string from `hime.sim.catalog` and a `SceneLayout` the task draws per seed, so a
layout is data (testable, printable) and the model compiles in ~10 ms. Design choices:
- The arm's joint frames, axes and limits are the Interbotix URDF's, the ones
  `hime.robots.kinematics` uses, so IK solved there lands the `tcp` site exactly here.
- Arm geoms do not collide (contype 0): grasping is a weld switched on by the world, the
  research notes' robust choice, and the scripted skills never need contact with walls.
- Boxes are lined black inside and their walls, like the bowl's, are tall enough that the
  front camera cannot see their floor or anything lying on it (tests check that with a
  segmentation render): contents are learnt only by inspecting with the wrist camera.
- Lighting is a headlight only (no shadows, no MSAA, no specular): two 224x224 frames cost
  a few ms on llvmpipe, and a face turned to the camera renders with its catalog colour.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pydantic import BaseModel, Field

from hime.robots.kinematics import JOINT_LIMITS
from hime.sim import catalog

FINGER_MIN, FINGER_MAX = 0.015, 0.037
"""Each finger's slide range from the gripper centre line (URDF), m."""
TCP_OFFSET = 0.093575
"""ee_gripper_link from gripper_link along x (fingertip centre), as in kinematics.M_HOME."""

BOX_INNER = 0.045
"""Half width of a box's interior (m)."""
BOX_WALL = 0.006
BOX_HEIGHT = 0.09
BOWL_INNER_R = 0.062
BOWL_HEIGHT = 0.10
PLATE_R = 0.06
CARD_HALF = (0.05, 0.06)
CARD_LIP = 0.06
"""Height of the recipe stand's front lip (hides the icons from the front camera)."""
SPOT_HALF = 0.028
FLOOR_Z = 0.002
"""Top of a container's floor above the table."""

PARK_Z = -3.0
"""Spare objects (those a human brings in later) wait on a hidden shelf far below the table."""

OBJECT_MASS = 0.04


class ObjectPlacement(BaseModel):
    id: str
    """Instance id: the kind's name, or "kind#k" when a task uses several copies."""
    kind: str
    xyz: tuple[float, float, float] | None = None
    """Where it starts: x, y; z is recomputed so it rests on what lies there. None parks it off stage."""
    yaw: float = 0.0


class SceneLayout(BaseModel):
    """Everything a task decides about the table of one episode."""

    places: list[str]
    objects: list[ObjectPlacement] = Field(default_factory=list)
    recipe: dict[str, int] | None = None
    """Ingredient -> patches per serving printed on the recipe card (order = rows)."""


def kind_of(obj_id: str) -> str:
    return obj_id.split("#", 1)[0]


def body_name(obj_id: str) -> str:
    return "obj_" + obj_id.replace(" ", "_").replace("#", "_")


def rest_height(kind: str) -> float:
    """Height of an object's centre when resting upright on a surface."""
    o = catalog.OBJECTS[kind]
    if o.shape in ("box",):
        return o.size[2]
    if o.shape == "sphere":
        return o.size[0]
    if o.shape == "cylinder":
        return o.size[1]
    return o.size[0]  # capsule lies on its side


def half_width(kind: str) -> float:
    """Half of an object's narrow horizontal width (what the fingers close on)."""
    o = catalog.OBJECTS[kind]
    return o.size[0]


def slots(place: str) -> list[tuple[float, float]]:
    """Resting xy offsets in a place where objects can lie side by side without touching."""
    kind = catalog.PLACES[place].kind
    if kind == "box":
        d = 0.022
        return [(0.0, 0.0), (-d, -d), (d, d), (-d, d), (d, -d)]
    if kind == "bowl":
        r = 0.038
        return [(0.0, 0.0)] + [(r * math.cos(a), r * math.sin(a)) for a in (k * math.pi / 3 for k in range(6))]
    if kind == "plate":
        d = 0.025
        return [(-d, -d), (d, d), (-d, d), (d, -d), (0.0, 0.0)]
    return [(0.0, 0.0), (0.03, 0.0), (-0.03, 0.0), (0.0, 0.03), (0.0, -0.03)]


def floor_z(place: str) -> float:
    kind = catalog.PLACES[place].kind
    if kind in ("box", "bowl"):
        return FLOOR_Z
    if kind == "plate":
        return 0.006
    return 0.0


def footprint(place: str) -> float:
    """Radius (bowl, plate, spot) or half width (box, card) within which something is "in" it."""
    kind = catalog.PLACES[place].kind
    return {
        "box": BOX_INNER,
        "bowl": BOWL_INNER_R,
        "plate": PLATE_R + 0.005,
        "card": CARD_HALF[0],
        "spot": SPOT_HALF + 0.012,
    }[kind]


def surface_z(xy: tuple[float, ...], places: list[str]) -> float:
    """Height of whatever an object at `xy` would rest on (a container's floor, a plate, the table)."""
    for place in places:
        p = catalog.PLACES[place]
        if p.kind not in ("box", "bowl", "plate"):
            continue
        dx, dy = xy[0] - p.xyz[0], xy[1] - p.xyz[1]
        inside = max(abs(dx), abs(dy)) <= footprint(place) if p.kind == "box" else math.hypot(dx, dy) <= footprint(place)
        if inside:
            return floor_z(place)
    return 0.0


def rgba(rgb: tuple[int, int, int], a: float = 1.0) -> str:
    return f"{rgb[0] / 255:.4f} {rgb[1] / 255:.4f} {rgb[2] / 255:.4f} {a}"


def _f(*v: float) -> str:
    return " ".join(f"{x:.5g}" for x in v)


@dataclass
class _Xml:
    parts: list[str] = field(default_factory=list)

    def add(self, s: str) -> None:
        self.parts.append(s)

    def box(self, name: str, pos: tuple[float, ...], half: tuple[float, ...], rgb: tuple[int, int, int],
            *, collide: bool = True, euler: float = 0.0) -> None:
        col = "" if collide else ' contype="0" conaffinity="0"'
        rot = f' euler="0 0 {euler:.5g}"' if euler else ""
        self.add(f'<geom name="{name}" type="box" pos="{_f(*pos)}" size="{_f(*half)}"{rot} rgba="{rgba(rgb)}"{col}/>')


def _box_place(x: _Xml, place: str) -> None:
    p = catalog.PLACES[place]
    cx, cy, _ = p.xyz
    n = place.replace(" ", "_")
    inner, t, h = BOX_INNER, BOX_WALL, BOX_HEIGHT
    black = catalog.BOX_INTERIOR_RGB
    x.box(f"{n}_floor", (cx, cy, FLOOR_Z / 2), (inner + 2 * t, inner + 2 * t, FLOOR_Z / 2), black)
    # Each wall is two layers: black facing in, the box colour facing out (and on top).
    for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        for layer, rgb, length in ((0, black, inner), (1, p.rgb, inner + 2 * t)):
            off = inner + t / 2 + layer * t
            half = (t / 2, length, h / 2) if sx else (length, t / 2, h / 2)
            x.box(f"{n}_wall{sx}{sy}{layer}", (cx + sx * off, cy + sy * off, h / 2), half, rgb)


def _bowl_place(x: _Xml, place: str) -> None:
    p = catalog.PLACES[place]
    cx, cy, _ = p.xyz
    n = place.replace(" ", "_")
    segs, t, h = 20, 0.006, BOWL_HEIGHT
    inner_rgb = (int(p.rgb[0] * 0.55), int(p.rgb[1] * 0.55), int(p.rgb[2] * 0.55))
    x.add(f'<geom name="{n}_floor" type="cylinder" pos="{_f(cx, cy, FLOOR_Z / 2)}" '
          f'size="{_f(BOWL_INNER_R + t, FLOOR_Z / 2)}" rgba="{rgba(inner_rgb)}"/>')
    half_len = (BOWL_INNER_R + t) * math.tan(math.pi / segs) + 0.001
    for k in range(segs):
        a = 2 * math.pi * k / segs
        r = BOWL_INNER_R + t / 2
        x.box(f"{n}_wall{k}", (cx + r * math.cos(a), cy + r * math.sin(a), h / 2), (t / 2, half_len, h / 2),
              p.rgb, euler=a)


def _flat_place(x: _Xml, place: str, recipe: dict[str, int] | None) -> None:
    p = catalog.PLACES[place]
    cx, cy, _ = p.xyz
    n = place.replace(" ", "_")
    if p.kind == "plate":
        # Seen as a disc; collides as a thin square (box contacts are analytic and cheap).
        x.add(f'<geom name="{n}" type="cylinder" pos="{_f(cx, cy, 0.003)}" size="{_f(PLATE_R, 0.003)}" '
              f'rgba="{rgba(p.rgb)}" contype="0" conaffinity="0"/>')
        x.add(f'<geom name="{n}_collider" type="box" pos="{_f(cx, cy, 0.003)}" size="{_f(PLATE_R, PLATE_R, 0.003)}" '
              f'group="3" rgba="1 1 1 0"/>')
    elif p.kind == "spot":
        if place == "table":
            return
        x.box(n, (cx, cy, 0.0006), (SPOT_HALF, SPOT_HALF, 0.0006), p.rgb, collide=False)
    elif p.kind == "card":
        x.box(n, (cx, cy, 0.001), (*CARD_HALF, 0.001), p.rgb)
        # A recipe stand's raised front lip, card-white: the front camera sees a blank white
        # panel where the card stands (not the icons, and no box-brown that reads as a box).
        x.box(f"{n}_lip", (cx + CARD_HALF[0] + 0.004, cy, CARD_LIP / 2), (0.004, CARD_HALF[1] + 0.004, CARD_LIP / 2),
              p.rgb)
        for row, (ing, count) in enumerate((recipe or {}).items()):
            for k in range(count):
                px = cx + 0.03 - 0.03 * row
                py = cy - 0.03 + 0.02 * k
                x.box(f"{n}_icon{row}_{k}", (px, py, 0.0022), (0.007, 0.007, 0.0003),
                      catalog.OBJECTS[ing].rgb, collide=False)


def object_geom(kind: str) -> str:
    o = catalog.OBJECTS[kind]
    c = rgba(o.rgb)
    # Rolling friction (condim 6) only for what rolls (balls, lying capsules): each contact
    # dimension is a solver row, and 12 ingredients on plates are most of the physics cost.
    condim = 6 if o.shape in ("sphere", "capsule") else 3
    common = f'rgba="{c}" mass="{OBJECT_MASS}" friction="1.0 0.01 0.004" condim="{condim}"'
    if o.shape == "box":
        return f'<geom type="box" size="{_f(*o.size)}" {common}/>'
    if o.shape == "sphere":
        return f'<geom type="sphere" size="{_f(o.size[0])}" {common}/>'
    if o.shape == "cylinder":
        return f'<geom type="cylinder" size="{_f(o.size[0], o.size[1])}" {common}/>'
    return f'<geom type="capsule" size="{_f(o.size[0], o.size[1])}" euler="0 1.5708 0" {common}/>'


def _arm() -> str:
    lim = JOINT_LIMITS
    dark, mid = (38, 38, 42), (70, 70, 76)
    return f"""
    <body name="base_link" pos="0 0 0">
      <geom type="cylinder" pos="0 0 0.036" size="0.07 0.036" rgba="{rgba(dark)}" class="arm"/>
      <body name="shoulder_link" pos="0 0 0.072" gravcomp="1">
        <joint name="waist" axis="0 0 1" range="{_f(*lim[0])}" class="arm"/>
        <geom type="cylinder" pos="0 0 0.02" size="0.045 0.022" rgba="{rgba(mid)}" class="arm"/>
        <body name="upper_arm_link" pos="0 0 0.03865" gravcomp="1">
          <joint name="shoulder" axis="0 1 0" range="{_f(*lim[1])}" class="arm"/>
          <geom type="capsule" fromto="0 0 0 0.04975 0 0.25" size="0.022" rgba="{rgba(dark)}" class="arm"/>
          <body name="upper_forearm_link" pos="0.04975 0 0.25" gravcomp="1">
            <joint name="elbow" axis="0 1 0" range="{_f(*lim[2])}" class="arm"/>
            <geom type="capsule" fromto="0 0 0 0.175 0 0" size="0.02" rgba="{rgba(dark)}" class="arm"/>
            <body name="lower_forearm_link" pos="0.175 0 0" gravcomp="1">
              <joint name="forearm_roll" axis="1 0 0" range="{_f(*lim[3])}" class="arm"/>
              <geom type="capsule" fromto="0 0 0 0.075 0 0" size="0.02" rgba="{rgba(mid)}" class="arm"/>
              <body name="wrist_link" pos="0.075 0 0" gravcomp="1">
                <joint name="wrist_angle" axis="0 1 0" range="{_f(*lim[4])}" class="arm"/>
                <geom type="capsule" fromto="0 0 0 0.065 0 0" size="0.018" rgba="{rgba(dark)}" class="arm"/>
                <body name="gripper_link" pos="0.065 0 0" gravcomp="1">
                  <joint name="wrist_rotate" axis="1 0 0" range="{_f(*lim[5])}" class="arm"/>
                  <geom type="box" pos="0.0215 0 0.0075" size="0.0215 0.02 0.0275" rgba="{rgba(mid)}" class="arm"/>
                  <geom type="box" pos="0.057 0 0.0105" size="0.014 0.045 0.016" rgba="{rgba(dark)}" class="arm"/>
                  <site name="tcp" pos="{TCP_OFFSET} 0 0" size="0.004" rgba="1 0 0 0" group="4"/>
                  <camera name="wrist" pos="0.03 0 0.055" xyaxes="0 -1 0 0.34 0 0.94" fovy="75"/>
                  <body name="left_finger_link" pos="0.066 0 0" gravcomp="1">
                    <joint name="left_finger" type="slide" axis="0 1 0" range="{FINGER_MIN} {FINGER_MAX}" class="finger"/>
                    <geom type="box" pos="0.0155 -0.003 0" size="0.0275 0.008 0.0145" rgba="{rgba(mid)}" class="arm"/>
                  </body>
                  <body name="right_finger_link" pos="0.066 0 0" gravcomp="1">
                    <joint name="right_finger" type="slide" axis="0 1 0" range="{-FINGER_MAX} {-FINGER_MIN}" class="finger"/>
                    <geom type="box" pos="0.0155 0.003 0" size="0.0275 0.008 0.0145" rgba="{rgba(mid)}" class="arm"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"""


ARM_JOINTS = ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")


def build_mjcf(layout: SceneLayout) -> str:
    """The whole model as MJCF text (see the module docstring for the choices)."""
    for place in layout.places:
        if place not in catalog.PLACES:
            raise ValueError(f"unknown place {place!r}; catalog has {sorted(catalog.PLACES)}")
    x = _Xml()
    x.box("table", (0.25, 0.0, -0.02), (0.45, 0.55, 0.02), catalog.TABLE_RGB)
    x.box("floor", (0.25, 0.0, -0.76), (3.0, 3.0, 0.02), (95, 95, 100), collide=False)
    x.box("backdrop", (-0.32, 0.0, 0.3), (0.01, 0.8, 0.5), (205, 205, 210), collide=False)
    x.box("park_shelf", (0.0, 0.0, PARK_Z - 0.02), (2.0, 2.0, 0.02), (0, 0, 0))
    for place in layout.places:
        kind = catalog.PLACES[place].kind
        if kind == "box":
            _box_place(x, place)
        elif kind == "bowl":
            _bowl_place(x, place)
        else:
            _flat_place(x, place, layout.recipe)
    bodies: list[str] = []
    welds: list[str] = []
    park_k = 0
    for o in layout.objects:
        if o.kind not in catalog.OBJECTS:
            raise ValueError(f"unknown object kind {o.kind!r}")
        if o.xyz is None:
            pos = (-1.0 + 0.1 * park_k, 0.0, PARK_Z + 0.05)
            park_k += 1
        else:
            pos = (o.xyz[0], o.xyz[1], surface_z(o.xyz[:2], layout.places) + rest_height(o.kind) + 0.001)
        bn = body_name(o.id)
        bodies.append(f'<body name="{bn}" pos="{_f(*pos)}" euler="0 0 {o.yaw:.4g}"><freejoint name="{bn}_free"/>'
                      f"{object_geom(o.kind)}</body>")
        welds.append(f'<weld name="grasp_{bn}" body1="gripper_link" body2="{bn}" active="false"/>')
    cam_pos = _f(*catalog.FRONT_CAMERA_POS)
    cam_axes = _f(*catalog.front_camera_xyaxes())
    actuators = "\n".join(
        f'<position name="{j}" joint="{j}" kp="400" dampratio="1" ctrlrange="{_f(*JOINT_LIMITS[i])}" forcerange="-60 60"/>'
        for i, j in enumerate(ARM_JOINTS)
    )
    return f"""<mujoco model="hime_wx250s">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.005" integrator="implicitfast" cone="elliptic" impratio="10">
    <flag sleep="enable"/>
  </option>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{catalog.CAMERA_SIZE}" offheight="{catalog.CAMERA_SIZE}"/>
    <headlight ambient="0.55 0.55 0.55" diffuse="0.45 0.45 0.45" specular="0 0 0"/>
    <rgba haze="0 0 0 0"/>
  </visual>
  <default>
    <default class="arm">
      <joint armature="0.1" damping="1" frictionloss="0.05"/>
      <geom contype="0" conaffinity="0"/>
    </default>
    <default class="finger">
      <joint armature="0.01" damping="2"/>
    </default>
  </default>
  <worldbody>
    <camera name="front" pos="{cam_pos}" xyaxes="{cam_axes}" fovy="{catalog.FRONT_CAMERA_FOVY}"/>
    {"".join(x.parts)}
    {_arm()}
    {"".join(bodies)}
  </worldbody>
  <equality>
    <joint joint1="left_finger" joint2="right_finger" polycoef="0 -1 0 0 0"/>
    {"".join(welds)}
  </equality>
  <actuator>
    {actuators}
    <position name="gripper" joint="left_finger" kp="300" dampratio="1" ctrlrange="{FINGER_MIN} {FINGER_MAX}"/>
  </actuator>
</mujoco>
"""
