"""The simulator's skills: subtask text -> a joint-space trajectory a VLA might execute.

Two halves, both pure: `parse_subtask` reads the plan grammar (tolerant of case, articles,
"into"/"onto", a trailing "(note)"), and `plan` turns a parsed skill into a (T, 7) trajectory of
joint targets + gripper opening, from top-down IK keyframes and smooth joint interpolation.
Durations are sized like the paper's episodes at 10 Hz (inspect ~140 steps, pick-and-place
~170-225, reset ~55-70) so an oracle-driven episode lands near the paper's step counts.

Skills see the world only through `SkillView`: where objects are and what lies in a place, as
a policy looking at the table would; never a task's hidden facts. A subtask naming an object
that is not where it says, or a place the table lacks, yields no trajectory (`None`): the
policy then stays put, as a VLA given an impossible instruction would do nothing useful.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hime.robots import kinematics
from hime.robots.kinematics import IKError
from hime.sim import catalog, scene

SAFE_Z = 0.16
"""Fingertip height for moving between places: above every wall with an object hanging below."""
INSPECT_ABOVE = 0.065
"""Fingertip height above a place's floor while inspecting (the wrist camera ~12 cm above it)."""
PLACE_CLEARANCE = 0.015
"""Drop height of an object's resting centre above its destination when the gripper opens."""


# --------------------------------------------------------------------------------------------
# parsing


@dataclass(frozen=True)
class Inspect:
    place: str


@dataclass(frozen=True)
class PickPlace:
    obj: str
    """Object kind (catalog name)."""
    src: str
    dst: str


@dataclass(frozen=True)
class Reset:
    pass


Skill = Inspect | PickPlace | Reset

_ARTICLES = re.compile(r"\b(the|a|an|my|your|its)\b")
_PICK = re.compile(
    r"^(?:pick(?: up)?|grab|take|move|put)\s+(?P<obj>.+?)\s+(?:from|off|out of)\s+(?P<src>.+?)\s+"
    r"and\s+(?:place|put|drop|move|set)(?:\s+it)?\s+(?:to|into|in|onto|on to|on|inside)\s+(?P<dst>.+)$"
)
_INSPECT = re.compile(r"^(?:inspect|look (?:into|in|at)|check|examine|read)\s+(?P<place>.+)$")
_RESET = re.compile(r"^(?:reset(?: arm| robot| pose)?|go home|return (?:to )?home|home)$")


def normalize(text: str) -> str:
    """Lowercase, drop a trailing "(note)", articles, punctuation and extra spaces."""
    t = text.strip().lower()
    t = re.sub(r"\([^)]*\)\s*$", "", t)
    t = re.sub(r"^\s*(?:\[[a-z]+\]\s*)", "", t)  # a stray "[current]" prefix
    t = re.sub(r"[.,;:!\"']", " ", t)
    t = _ARTICLES.sub(" ", t)
    return re.sub(r"\s+", " ", t).strip()


def _resolve(name: str, vocabulary: list[str]) -> str | None:
    """Exact name, else the only vocabulary entry that contains it as whole words ("recipe")."""
    name = name.strip()
    if name in vocabulary:
        return name
    hits = [v for v in vocabulary if re.search(rf"\b{re.escape(name)}\b", v)]
    return hits[0] if len(hits) == 1 else None


def parse_subtask(text: str) -> Skill | None:
    """The skill a subtask names, in catalog vocabulary; None when it is not the grammar.

    Places that are not catalog names ("tomato plate") are kept verbatim in a PickPlace so the
    caller can resolve them against what it sees; objects must be catalog kinds.
    """
    t = normalize(text)
    if _RESET.match(t):
        return Reset()
    places = list(catalog.PLACES)
    m = _INSPECT.match(t)
    if m:
        place = _resolve(m["place"], places)
        return Inspect(place) if place else None
    m = _PICK.match(t)
    if m:
        obj = _resolve(m["obj"], list(catalog.OBJECTS))
        if obj is None:
            return None
        src = _resolve(m["src"], places) or m["src"].strip()
        dst = _resolve(m["dst"], places) or m["dst"].strip()
        return PickPlace(obj, src, dst)
    return None


# --------------------------------------------------------------------------------------------
# what a skill may see


class SkillView(Protocol):
    """Read-only: what a policy looking at the table could tell (positions, what lies where)."""

    @property
    def places(self) -> list[str]: ...
    def contents(self, place: str) -> list[str]: ...
    def object_xyz(self, obj_id: str) -> np.ndarray: ...
    def free_slot(self, place: str) -> np.ndarray: ...
    def holding(self) -> str | None: ...


def resolve_place(name: str, view: SkillView) -> str | None:
    """A layout place for a name; "<ingredient> plate" means the plate that ingredient lies on."""
    if name in view.places:
        return name
    m = re.match(r"^(?P<kind>.+?) plate$", name)
    if m and m["kind"] in catalog.OBJECTS:
        for place in view.places:
            if catalog.PLACES[place].kind == "plate" and any(
                scene.kind_of(o) == m["kind"] for o in view.contents(place)
            ):
                return place
    return None


# --------------------------------------------------------------------------------------------
# trajectories


@dataclass
class Trajectory:
    """Joint targets (T, 7) and the index after which the gripper should hold `grasped`."""

    actions: np.ndarray
    check_grasp_at: int | None = None
    grasped: str | None = None


def _smooth(n: int) -> np.ndarray:
    s = np.arange(1, n + 1) / n
    return s * s * (3 - 2 * s)


class _Builder:
    def __init__(self, q: np.ndarray, opening: float) -> None:
        self.q = np.asarray(q, dtype=float).copy()
        self.g = float(opening)
        self.rows: list[np.ndarray] = []

    def to_q(self, q1: np.ndarray, n: int, g1: float | None = None) -> None:
        g1 = self.g if g1 is None else g1
        s = _smooth(max(n, 1))[:, None]
        q_part = self.q + (q1 - self.q) * s
        g_part = self.g + (g1 - self.g) * s
        self.rows.append(np.hstack([q_part, g_part]))
        self.q, self.g = np.asarray(q1, dtype=float).copy(), g1

    def to_xyz(self, xyz: np.ndarray, n: int, g1: float | None = None) -> None:
        self.to_q(kinematics.ik(kinematics.down_pose(xyz), self.q), n, g1)

    def grip(self, g1: float, n: int) -> None:
        self.to_q(self.q, n, g1)

    def hold(self, n: int) -> None:
        self.to_q(self.q, n)

    @property
    def length(self) -> int:
        return sum(len(r) for r in self.rows)

    def done(self) -> np.ndarray:
        return np.vstack(self.rows)


def _travel_steps(a: np.ndarray, b: np.ndarray, lo: int, hi: int, speed: float = 0.006) -> int:
    """Steps for a move at ~6 mm per 0.1 s step (a careful VLA's pace), within [lo, hi]."""
    return int(min(max(np.linalg.norm(np.asarray(b) - np.asarray(a)) / speed, lo), hi))


def travel_z(xy: np.ndarray) -> float:
    """SAFE_Z, or lower where the arm cannot reach that high pointing down (far places)."""
    return min(SAFE_Z, kinematics.topdown_max_height(math.hypot(float(xy[0]), float(xy[1]))))


def _above(xy: np.ndarray) -> np.ndarray:
    return np.array([xy[0], xy[1], travel_z(xy)])


def _rise(b: _Builder) -> np.ndarray:
    """Lift straight up to the travel height first (never drag through a wall)."""
    p = kinematics.fk(b.q)[:3, 3]
    if p[2] < travel_z(p) - 0.02:
        b.to_xyz(_above(p), 15)
    return kinematics.fk(b.q)[:3, 3]


def plan(skill: Skill, q: np.ndarray, opening: float, view: SkillView) -> Trajectory | None:
    """A trajectory for a skill from joints `q`, or None when it cannot be done here."""
    try:
        if isinstance(skill, Reset):
            return _plan_reset(q, opening)
        if isinstance(skill, Inspect):
            return _plan_inspect(skill, q, opening, view)
        return _plan_pick(skill, q, opening, view)
    except IKError:
        return None


def _plan_reset(q: np.ndarray, opening: float) -> Trajectory:
    b = _Builder(q, opening)
    _rise(b)
    b.to_q(kinematics.HOME_Q, 45, 1.0)
    b.hold(8)
    return Trajectory(b.done())


def _plan_inspect(skill: Inspect, q: np.ndarray, opening: float, view: SkillView) -> Trajectory | None:
    if skill.place not in view.places or catalog.PLACES[skill.place].kind not in ("box", "bowl", "card", "plate"):
        return None
    pl = catalog.PLACES[skill.place]
    b = _Builder(q, opening)
    p = _rise(b)
    above = _above(np.array(pl.xyz))
    b.to_xyz(above, _travel_steps(p, above, 40, 60, speed=0.005), 1.0)
    b.to_xyz(np.array([pl.xyz[0], pl.xyz[1], scene.floor_z(skill.place) + INSPECT_ABOVE]), 35)
    b.hold(60)
    return Trajectory(b.done())


def _plan_pick(skill: PickPlace, q: np.ndarray, opening: float, view: SkillView) -> Trajectory | None:
    src, dst = resolve_place(skill.src, view), resolve_place(skill.dst, view)
    if src is None or dst is None or src == dst:
        return None
    candidates = [o for o in view.contents(src) if scene.kind_of(o) == skill.obj]
    if not candidates:
        return None
    obj = candidates[0]
    at = view.object_xyz(obj)
    slot = view.free_slot(dst)
    drop = np.array([slot[0], slot[1], scene.floor_z(dst) + scene.rest_height(skill.obj) + PLACE_CLEARANCE])
    open_to = 0.7 if catalog.PLACES[src].kind in ("box", "bowl") else 1.0
    b = _Builder(q, opening)
    p = _rise(b)
    above = _above(at)
    b.to_xyz(above, _travel_steps(p, above, 25, 45), open_to)
    b.to_xyz(at, 22)
    b.grip(0.0, 10)
    check = b.length
    b.to_xyz(above, 25)
    dst_above = _above(drop)
    b.to_xyz(dst_above, _travel_steps(above, dst_above, 30, 50))
    b.to_xyz(drop, 22)
    b.grip(1.0, 8)
    b.to_xyz(dst_above, 22)
    b.hold(5)
    return Trajectory(b.done(), check_grasp_at=check, grasped=obj)


def describe(skill: Skill) -> str:
    """A skill back in the grammar (logs, tests)."""
    if isinstance(skill, Reset):
        return "reset"
    if isinstance(skill, Inspect):
        return f"inspect {skill.place}"
    return f"pick up {skill.obj} from {skill.src} and place it to {skill.dst}"
