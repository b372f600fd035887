"""The stand-in's judgement rules that bit the simulator benchmark: twins in the bowl, a steady
inspection, one box per object, and remembering which plate holds an ingredient."""

from __future__ import annotations

import numpy as np

from hime.sim.standin import facts as F
from hime.sim.standin import reasoning as R
from hime.sim.standin.brain import _merge_observed
from hime.sim.standin.eyes import View, judge
from hime.sim.standin.understand import Subtask, parse_subtask

PICK = parse_subtask("pick up tomato from left plate and place it to bowl")
HELD = View(wrist_kind="bowl", wrist_objects=["tomato"], wrist_over="bowl", held="tomato")
# over the bowl, a tomato inside, the gripper's load hidden by the fingers (or released)
OVER = View(wrist_kind="bowl", wrist_objects=["tomato"], wrist_over="bowl")
TRAVEL = View()


def moving(n: int) -> list[np.ndarray]:
    return [np.full((8, 16, 3), 20 * k, np.uint8) for k in range(n)]


def resting(n: int) -> list[np.ndarray]:
    return [np.zeros((8, 16, 3), np.uint8)] * n


def test_a_twin_in_the_bowl_is_no_proof_while_the_arm_moves() -> None:
    views = [HELD, HELD, OVER, OVER]
    assert not judge(PICK, views, moving(4))  # the Sentry: still descending with it, held unseen
    assert judge(PICK, [HELD, OVER, OVER, OVER], moving(1) + resting(3))  # at rest after the release
    # a sample over the subtask: carried early, in the last two samples not held
    assert judge(PICK, [TRAVEL, HELD, OVER, OVER], moving(4), recent=None, twins=True)
    assert not judge(PICK, [TRAVEL, HELD, HELD, OVER], moving(4), recent=None, twins=True)
    # the first tomato: nothing like it in the bowl yet, so one sight after carrying it suffices
    assert judge(PICK, [TRAVEL, HELD, HELD, OVER], moving(4), recent=None, twins=False)


def test_the_sentry_wants_a_steady_look_into_a_box() -> None:
    sub = Subtask("inspect", place="left box")
    inside = View(wrist_kind="box_interior", wrist_objects=["red block"], wrist_over="left box")
    assert not judge(sub, [TRAVEL, TRAVEL, inside, inside], moving(4))  # seen on the way down
    assert not judge(sub, [TRAVEL, TRAVEL, TRAVEL, inside], moving(1) + resting(3))  # one glimpse
    assert judge(sub, [TRAVEL, inside, inside, inside], moving(1) + resting(3))
    neighbour = View(wrist_kind="box_interior", wrist_objects=["blue ball"], wrist_over="middle box")
    assert not judge(sub, [TRAVEL, neighbour, neighbour, neighbour], moving(1) + resting(3))


def beliefs(**kw: object) -> R.Beliefs:
    return R.Beliefs("object_search", "Three boxes on the table hide one object each.", [], [], **kw)  # type: ignore[arg-type]


def test_an_object_is_in_one_box_only() -> None:
    b = beliefs()
    observed = [F.Fact("box", "middle box", ["orange ball"], frame=2),
                F.Fact("box", "left box", ["orange ball"], frame=6)]
    _merge_observed(b, observed, Subtask("inspect", place="left box"))
    assert b.boxes == {"left box": ["orange ball"]}
    # memory already places it: a frame showing it in a neighbour was misattributed
    b = beliefs(boxes={"left box": ["orange ball"]})
    _merge_observed(b, [F.Fact("box", "middle box", ["orange ball", "cyan cylinder"], frame=3)], None)
    assert b.boxes == {"left box": ["orange ball"]}


def test_an_ingredient_plate_is_remembered_from_the_plan() -> None:
    took = parse_subtask("pick up mushroom from right plate and place it to bowl")
    assert took is not None
    b = R.Beliefs("counting", "Read the recipe card and put the ingredients for 1 serving into the bowl.",
                  [], [Subtask("inspect", place="recipe card"), took], recipe={"mushroom": 2})
    assert R.plate_of(b, "mushroom") == "right plate"  # not in view now (the arm hides it)
    steps = R.plan_counting(b)
    assert [(s.sub.src, s.done) for s in steps[1:]] == [("right plate", True), ("right plate", False)]
    assert steps[2].note is None
