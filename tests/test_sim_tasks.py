"""The three task families: seeded variety, oracle episodes to full progress, events, facts."""

from __future__ import annotations

import pytest

from hime.schema import MemoryRecord
from hime.sim import catalog, scene
from hime.sim.harness import SimEpisode, run_oracle
from hime.sim.tasks import FAMILIES, fact_hit, make_task
from sim_helpers import drive

TOTALS = {"object_search": 6, "counting": 7, "rearrangement": 6}


@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_tasks_vary_by_seed_and_use_catalog_vocabulary(name: str) -> None:
    tasks = [make_task(name, s) for s in range(6)]
    assert len({repr(t.secrets) for t in tasks}) >= 4
    for t in tasks:
        assert t.total == TOTALS[name]
        assert t.instruction and t.sentry_criteria and t.tag_examples and t.events
        assert all(p in catalog.PLACES for p in t.layout.places)
        assert all(o.kind in catalog.OBJECTS for o in t.layout.objects)
        for sub in t.subtasks:  # every ground-truth subtask is in the grammar the policy reads
            from hime.sim.skills import parse_subtask

            assert parse_subtask(sub.text) is not None, sub.text


def test_unknown_task_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match="unknown task"):
        make_task("juggling", 0)


@pytest.mark.parametrize(("name", "seed"), [(n, s) for n in sorted(FAMILIES) for s in (0, 1)])
def test_oracle_episode_reaches_full_progress(name: str, seed: int) -> None:
    with SimEpisode(name, seed, grasp_failure_rate=0.1, render=False) as ep:
        assert ep.progress() == (0, TOTALS[name])
        assert ep.subtasks_total == TOTALS[name]
        steps = run_oracle(ep, max_steps=1600)
        assert ep.progress() == (TOTALS[name], TOTALS[name])
        assert ep.oracle_next() is None
        assert 700 <= steps <= 1600
        assert all(e.fired_at is not None for e in ep.task.events)


def test_counting_without_resets_between_identical_items() -> None:
    """The runtime may reset the policy only when the subtask text changes."""
    with SimEpisode("counting", 0, grasp_failure_rate=0.0, render=False) as ep:
        run_oracle(ep, max_steps=2000, reset_each_item=False)
        assert ep.progress() == (7, 7)


def test_object_search_event_adds_the_favourite_to_the_unsorted_box() -> None:
    with SimEpisode("object_search", 2, grasp_failure_rate=0.0, render=False) as ep:
        sec = ep.task.secrets
        added, fav_box = sec["added"], sec["favourite_box"]
        assert ep.robot.place_of(added) is None  # off stage until the human acts
        assert ep.on_step(10) == []
        for i, x in enumerate(sec["table_objects"][: sec["event_after_sorted"]]):
            assert ep.on_step(10 + i) == []
            ep.robot.put(f"{x}#2", sec["targets"][x])  # a sorting lands (by hand, for speed)
        said = ep.on_step(11)
        assert said == [f"I just put {'an' if added[0] in 'aeiou' else 'a'} {added} into the {fav_box}."]
        assert ep.robot.place_of(added) == fav_box
        assert ep.on_step(12) == []  # fires once
        # world-state progress: the sorted objects count, nothing was inspected
        assert ep.progress() == (sec["event_after_sorted"], 6)


def test_counting_event_after_two_items_in_the_bowl() -> None:
    with SimEpisode("counting", 1, render=False) as ep:
        plates = ep.task.secrets["plates"]
        kind = next(iter(ep.task.secrets["final"]))
        after = ep.task.secrets["event_after_picks"]
        ids = ep.robot.contents(plates[kind])[:after]
        for i, obj in enumerate(ids):
            assert ep.on_step(i) == []
            ep.robot.put(obj, "bowl")
        said = ep.on_step(after)
        assert said and ("instead of" in said[0] or "one more serving" in said[0])
        assert ep.progress()[0] == after  # the right ingredient counts; the recipe was not read yet


def test_rearrangement_restore_counts_only_after_collection() -> None:
    with SimEpisode("rearrangement", 0, render=False) as ep:
        toys = list(ep.task.secrets["layout"])
        assert ep.progress() == (0, 6)  # toys on their spots do not count as restored
        for t in toys:
            ep.robot.put(t, "storage box")
        assert ep.progress() == (3, 6)
        assert ep.on_step(5) == ["Now put everything back."]
        assert ep.oracle_next().endswith(tuple(ep.task.secrets["destinations"].values()))
        for t, dest in ep.task.secrets["destinations"].items():
            ep.robot.put(t, dest)
        assert ep.progress() == (6, 6)


def _rec(i: int, tags: list[str], text: str) -> MemoryRecord:
    return MemoryRecord(id=i, tags=tags, text=text)


def test_fact_hit_needs_every_set_in_a_current_record() -> None:
    facts = [{"left box", "red"}, {"bowl"}]
    assert not fact_hit(facts, [_rec(1, ["left box"], "holds a red block")])
    assert fact_hit(facts, [_rec(1, ["Left Box"], "holds a RED block"), _rec(2, [], "two in the bowl")])
    past = _rec(1, ["left box", "past"], "held a red block")
    assert not fact_hit(facts, [past, _rec(2, [], "bowl")])
    assert fact_hit(None, []) and fact_hit([], [])


def test_facts_needed_follow_the_next_memory_dependent_subtask() -> None:
    with SimEpisode("object_search", 0, render=False) as ep:
        sec = ep.task.secrets
        x = sec["table_objects"][0]
        assert ep.facts_needed() is None  # the next subtask is an inspection: memory needs nothing yet
        drive(ep.robot, ep.policy, "inspect left box")
        ep.policy.reset()
        drive(ep.robot, ep.policy, "inspect middle box")
        ep.policy.reset()
        drive(ep.robot, ep.policy, "inspect right box")
        assert ep.progress() == (3, 6)
        assert ep.facts_needed() == [{sec["targets"][x], x.split()[0]}]
        ep.robot.put(f"{x}#2", sec["targets"][x])
        y = sec["table_objects"][1]
        assert ep.facts_needed() == [{sec["targets"][y], y.split()[0]}]
        assert ep.subtask_done(f"pick up {x} from table and place it to {sec['targets'][x]}") is False
        assert ep.subtask_done("inspect the right box") is True
        assert ep.subtask_done("reset") is False  # the arm is still over the right box
        assert ep.subtask_done("gibberish") is None


def test_scene_places_are_built_for_each_task() -> None:
    for name in FAMILIES:
        xml = scene.build_mjcf(make_task(name, 0).layout)
        assert "recipe_card_icon" in xml if name == "counting" else "recipe_card" not in xml
