"""Subtask parsing, the scripted skill policy, and each skill's effect on the world."""

from __future__ import annotations

import numpy as np
import pytest

from hime.policies.scripted import ScriptedSkillPolicy
from hime.protocols import Policy
from hime.robots import kinematics as k
from hime.sim import skills
from hime.sim.skills import Inspect, PickPlace, Reset, parse_subtask
from hime.sim.world import SimWorld, WorldView
from sim_helpers import drive, small_layout, state_close


@pytest.mark.parametrize(
    ("text", "skill"),
    [
        ("inspect left box", Inspect("left box")),
        ("Inspect the Recipe Card (check what it needs)", Inspect("recipe card")),
        ("[current] inspect the middle box.", Inspect("middle box")),
        ("pick up red block from table and place it to left box", PickPlace("red block", "table", "left box")),
        ("Pick up the red block from the table and place it into the left box",
         PickPlace("red block", "table", "left box")),
        ("pick up tomato from tomato plate and put it in the bowl (2nd of 3)",
         PickPlace("tomato", "tomato plate", "bowl")),
        ("pick up blue ball from spot 2 and place it onto plate", PickPlace("blue ball", "spot 2", "plate")),
        ("Reset", Reset()),
        ("reset (go home)", Reset()),
    ],
)
def test_parse_is_tolerant(text: str, skill: skills.Skill) -> None:
    assert parse_subtask(text) == skill


@pytest.mark.parametrize("text", ["", "dance", "pick up the unicorn from table and place it to plate",
                                  "inspect the kitchen", "pick up red block and place it to plate"])
def test_parse_rejects_what_is_not_the_grammar(text: str) -> None:
    assert parse_subtask(text) is None


@pytest.fixture
def world():
    w = SimWorld(small_layout(), seed=1, grasp_failure_rate=0.0, render=False)
    w.connect()
    yield w
    w.disconnect()


def test_policy_protocol_and_chunk_shape(world: SimWorld) -> None:
    policy = ScriptedSkillPolicy(WorldView(world))
    assert isinstance(policy, Policy)
    chunk = policy.infer(world.observe(), "inspect middle box")
    assert chunk.shape == (10, 7) and policy.status == "running"


@pytest.mark.parametrize("text", ["dance", "pick up green cylinder from table and place it to plate",
                                  "pick up red block from table and place it to plate", "inspect bowl"])
def test_unparseable_or_impossible_subtask_holds_still(world: SimWorld, text: str) -> None:
    """Garbage, an absent object, an object not at the named place, a place not on this table."""
    policy = ScriptedSkillPolicy(WorldView(world))
    before, state = world.positions(), world.joints()
    steps = drive(world, policy, text, max_steps=30)
    assert policy.status == "holding" and steps == 5
    for _ in range(4):
        chunk = policy.infer(world.observe(), text)
        assert np.allclose(chunk, chunk[0]) and state_close(chunk[0], world.joints(), 1e-6)
        for a in chunk[:5]:
            world.act(a)
    after = world.positions()
    assert all(np.allclose(before[o], after[o], atol=2e-3) for o in before)
    assert state_close(world.joints()[:6], state[:6], 0.01)
    assert world.inspections() == {}


@pytest.mark.parametrize("seed", [0, 1])
def test_each_skill_completes_in_the_world(seed: int) -> None:
    w = SimWorld(small_layout(), seed=seed, grasp_failure_rate=0.0, render=False)
    w.connect()
    try:
        policy = ScriptedSkillPolicy(WorldView(w))
        n_inspect = drive(w, policy, "inspect left box")
        assert w.inspected("left box") and not w.inspected("right box")
        assert 100 <= n_inspect <= 160
        policy.reset()
        n_pick = drive(w, policy, "pick up the blue ball from the table and place it into the middle box")
        assert w.place_of("blue ball") == "middle box" and w.holding() is None
        assert 150 <= n_pick <= 250
        policy.reset()
        n_pick2 = drive(w, policy, "pick up red block from left box and place it to plate")
        assert w.place_of("red block") == "plate"
        assert 150 <= n_pick2 <= 250
        policy.reset()
        n_reset = drive(w, policy, "reset")
        for _ in range(3):
            w.act(np.concatenate([k.HOME_Q, [1.0]]))
        assert w.at_home()
        assert 50 <= n_reset <= 90
    finally:
        w.disconnect()


def test_same_task_continues_and_a_new_task_restarts(world: SimWorld) -> None:
    policy = ScriptedSkillPolicy(WorldView(world))
    obs = world.observe()
    first = policy.infer(obs, "inspect right box")
    for a in first[:5]:
        world.act(a)
    second = policy.infer(world.observe(), "Inspect the right box (again)")  # same skill: continue
    assert np.allclose(second[:5], first[5:])
    other = policy.infer(world.observe(), "inspect left box")  # restart from the measured state
    assert not np.allclose(other[:5], first[5:])
    policy.reset()
    assert policy.status == "idle"


def test_failed_grasp_is_retried_and_then_succeeds() -> None:
    w = SimWorld(small_layout(), seed=3, grasp_failure_rate=0.5, render=False)
    w.connect()
    try:
        policy = ScriptedSkillPolicy(WorldView(w), max_retries=6)
        drive(w, policy, "pick up yellow duck from table and place it to plate", max_steps=1500)
        assert w.place_of("yellow duck") == "plate"
        assert w.grasp_attempts == w.grasp_failures + 1
    finally:
        w.disconnect()


def test_a_repeated_pick_is_done_again_after_idling(world: SimWorld) -> None:
    """Counting asks for the same pick twice in a row; the runtime may not reset in between."""
    world.put("pink block", "table")
    policy = ScriptedSkillPolicy(WorldView(world), redo_after=20)
    text = "pick up pink block from table and place it to left box"
    drive(world, policy, text)
    assert world.place_of("pink block") == "left box"
    for _ in range(8):  # no pink block left on the table: asking again only idles
        for a in policy.infer(world.observe(), text)[:5]:
            world.act(a)
    assert policy.status == "finished" and world.place_of("pink block") == "left box"


def test_a_held_subtask_starts_once_the_object_appears(world: SimWorld) -> None:
    policy = ScriptedSkillPolicy(WorldView(world))
    text = "pick up pink block from right box and place it to plate"
    drive(world, policy, text, max_steps=20)
    assert policy.status == "holding"
    world.put("pink block", "right box")  # the human brings it
    for _ in range(3):  # within `horizon` steps the policy looks again
        for a in policy.infer(world.observe(), text)[:5]:
            world.act(a)
    assert policy.status == "running"
    drive(world, policy, text, max_steps=400)
    assert world.place_of("pink block") == "plate"
