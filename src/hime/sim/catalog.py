"""The simulator's static, public knowledge: object kinds, their looks, and the named places.

This is what a person setting up the real table would know and write down (what a "tomato"
looks like, where the left box stands, where the front camera is). The scene builder places
things from it, and the stand-in VLM's perception may read it, as a real model is told what the
objects are called. It holds nothing about a particular episode: which box holds what, the
recipe, the preference, are drawn per seed by the tasks and reach the stand-in only as pixels or
as the human's words.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel

Shape = Literal["box", "sphere", "cylinder", "capsule"]


class ObjectKind(BaseModel):
    name: str
    """What the prompts call it ("red block"); one or two words, unique."""
    shape: Shape
    rgb: tuple[int, int, int]
    size: tuple[float, float, float]
    """MuJoCo geom size (half-extents for a box; radius[, half-height] otherwise), metres."""


class Place(BaseModel):
    name: str
    kind: Literal["box", "plate", "bowl", "card", "spot"]
    xyz: tuple[float, float, float]
    """Centre of the place's floor on the table, in the robot base frame (metres)."""
    rgb: tuple[int, int, int] = (120, 120, 120)


# Hues far apart so that a colour classifier on 224x224 renders separates them robustly.
OBJECTS: dict[str, ObjectKind] = {
    o.name: o
    for o in [
        ObjectKind(name="red block", shape="box", rgb=(215, 35, 35), size=(0.016, 0.016, 0.016)),
        ObjectKind(name="blue ball", shape="sphere", rgb=(35, 75, 220), size=(0.018, 0.0, 0.0)),
        ObjectKind(name="green cylinder", shape="cylinder", rgb=(40, 170, 60), size=(0.016, 0.018, 0.0)),
        ObjectKind(name="yellow duck", shape="capsule", rgb=(235, 205, 30), size=(0.014, 0.012, 0.0)),
        ObjectKind(name="purple block", shape="box", rgb=(140, 50, 200), size=(0.016, 0.016, 0.016)),
        ObjectKind(name="orange ball", shape="sphere", rgb=(245, 125, 25), size=(0.018, 0.0, 0.0)),
        ObjectKind(name="cyan cylinder", shape="cylinder", rgb=(30, 200, 205), size=(0.016, 0.018, 0.0)),
        ObjectKind(name="pink block", shape="box", rgb=(240, 110, 175), size=(0.016, 0.016, 0.016)),
        # Counting ingredients (several copies of each on its plate)
        ObjectKind(name="tomato", shape="sphere", rgb=(225, 40, 30), size=(0.017, 0.0, 0.0)),
        ObjectKind(name="cheese", shape="box", rgb=(245, 200, 40), size=(0.017, 0.017, 0.012)),
        ObjectKind(name="lettuce", shape="cylinder", rgb=(60, 190, 60), size=(0.018, 0.010, 0.0)),
        ObjectKind(name="mushroom", shape="capsule", rgb=(150, 100, 60), size=(0.013, 0.010, 0.0)),
    ]
}

BOX_INTERIOR_RGB = (12, 12, 12)
"""The paper's boxes are lined black inside so contents stand out (appendix, Sentry criteria)."""
TABLE_RGB = (196, 178, 150)
CARD_RGB = (245, 245, 240)

PLACES: dict[str, Place] = {
    p.name: p
    for p in [
        # "left"/"right" as a person facing the robot sees them, i.e. as they appear in the front
        # camera's image (the robot's right, -y, is the image's left).
        Place(name="left box", kind="box", xyz=(0.25, -0.19, 0.0), rgb=(150, 110, 70)),
        Place(name="middle box", kind="box", xyz=(0.29, 0.0, 0.0), rgb=(150, 110, 70)),
        Place(name="right box", kind="box", xyz=(0.25, 0.19, 0.0), rgb=(150, 110, 70)),
        Place(name="bowl", kind="bowl", xyz=(0.25, 0.0, 0.0), rgb=(90, 90, 110)),
        Place(name="plate", kind="plate", xyz=(0.38, 0.16, 0.0), rgb=(235, 235, 235)),
        Place(name="left plate", kind="plate", xyz=(0.38, -0.15, 0.0), rgb=(235, 235, 235)),
        Place(name="middle plate", kind="plate", xyz=(0.42, 0.0, 0.0), rgb=(235, 235, 235)),
        Place(name="right plate", kind="plate", xyz=(0.38, 0.15, 0.0), rgb=(235, 235, 235)),
        Place(name="recipe card", kind="card", xyz=(0.24, 0.19, 0.0), rgb=CARD_RGB),
        Place(name="storage box", kind="box", xyz=(0.25, -0.17, 0.0), rgb=(150, 110, 70)),
        Place(name="spot 1", kind="spot", xyz=(0.35, -0.07, 0.0), rgb=(180, 162, 136)),
        Place(name="spot 2", kind="spot", xyz=(0.44, -0.12, 0.0), rgb=(180, 162, 136)),
        Place(name="spot 3", kind="spot", xyz=(0.44, 0.03, 0.0), rgb=(180, 162, 136)),
        Place(name="spot 4", kind="spot", xyz=(0.34, 0.07, 0.0), rgb=(180, 162, 136)),
        Place(name="table", kind="spot", xyz=(0.42, -0.06, 0.0), rgb=TABLE_RGB),
    ]
}
"""Every task uses a subset; names are what plans and prompts say ("inspect left box")."""

FRONT_CAMERA_POS: tuple[float, float, float] = (0.95, 0.0, 0.36)
FRONT_CAMERA_TARGET: tuple[float, float, float] = (0.25, 0.0, 0.06)
FRONT_CAMERA_FOVY = 50.0
"""The fixed third-person camera: across the table, facing the robot (its calibration is public,
as a real camera's would be). MuJoCo convention: looks along -z of its frame, x right, y up."""
CAMERA_SIZE = 224


def front_camera_xyaxes() -> tuple[float, float, float, float, float, float]:
    """The front camera's MJCF `xyaxes` (image right, image up), from its position and target."""
    px, py, pz = FRONT_CAMERA_POS
    tx, ty, tz = FRONT_CAMERA_TARGET
    f = (tx - px, ty - py, tz - pz)
    n = (f[0] ** 2 + f[1] ** 2 + f[2] ** 2) ** 0.5
    f = (f[0] / n, f[1] / n, f[2] / n)
    # right = f x z_world, up = right x f
    r = (f[1], -f[0], 0.0)
    rn = (r[0] ** 2 + r[1] ** 2) ** 0.5
    r = (r[0] / rn, r[1] / rn, 0.0)
    u = (r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0])
    return (*r, *u)
