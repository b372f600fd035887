"""Working and procedural memory: bounded frames, uniform subtask samples, plan bookkeeping."""

from __future__ import annotations

import numpy as np
import pytest

from hime import Frame, Observation, PlanList, ProceduralMemory, WorkingMemory, composite
from hime.agent import fact_hit
from hime.schema import MemoryRecord


def frame(step: int) -> Frame:
    return Frame(image=np.full((2, 4, 3), step % 255, np.uint8), step=step, t=step / 10)


def test_composite_is_wrist_left_front_right() -> None:
    wrist = np.zeros((224, 224, 3), np.uint8)
    front = np.full((224, 224, 3), 255, np.uint8)
    img = composite(Observation(images={"front": front, "wrist": wrist}, state=np.zeros(7)))
    assert img.shape == (224, 448, 3)
    assert img[:, :224].max() == 0 and img[:, 224:].min() == 255
    with pytest.raises(KeyError, match="wrist"):
        composite(Observation(images={"front": front}, state=np.zeros(7)))


def test_window_is_the_last_frames_oldest_first() -> None:
    wm = WorkingMemory(window=8)
    for s in range(100):
        wm.add(frame(s))
    assert [f.step for f in wm.window()] == list(range(92, 100))
    assert [f.step for f in wm.window(3)] == [97, 98, 99]
    wm.start_subtask(1)
    for s in range(100, 103):
        wm.add(Frame(image=np.zeros((2, 4, 3), np.uint8), step=s, t=s / 10, subtask_index=1))
    assert [f.step for f in wm.window(current_only=True)] == [100, 101, 102]  # the Sentry's view
    assert len(wm.window()) == 8


@pytest.mark.parametrize("length", [5, 40, 333, 1500])
def test_subtask_sample_spans_the_whole_subtask_in_bounded_memory(length: int) -> None:
    wm = WorkingMemory(window=8, keep=32)
    for s in range(50):
        wm.add(frame(s))
    wm.start_subtask(1)
    for s in range(50, 50 + length):
        wm.add(frame(s))
    sample = [f.step for f in wm.subtask_sample(8)]
    assert len(sample) == min(8, length)
    assert sample[0] == 50 and sample[-1] == 50 + length - 1  # first and latest frame of the subtask
    assert sample == sorted(set(sample))
    if length >= 40:
        gaps = np.diff(sample)
        assert gaps.max() <= 2.5 * length / 7  # spread out, not clustered at the end
    assert len(wm._segment) < 64  # thinning keeps memory bounded


def test_plan_changes_count_subtask_switches_and_keep_history() -> None:
    pm = ProceduralMemory(instruction="do it")
    assert pm.current_text is None
    assert pm.set_plan(PlanList.from_texts(["a", "b"]), step=0, source="planner")
    assert not pm.set_plan(PlanList.from_texts(["a", "b", "c"]), step=5, source="planner")
    assert pm.set_plan(PlanList.from_texts(["a", "b", "c"], done=1), step=9, source="planner")
    assert pm.current_text == "b" and pm.subtask_index == 2 and len(pm.history) == 3
    # the same pick planned twice in a row: ticking off the first starts a fresh subtask
    assert pm.set_plan(PlanList.from_texts(["a", "b", "b"], done=2), step=12, source="planner")
    assert pm.subtask_index == 3


def test_single_subtask_planners_build_a_running_plan() -> None:
    pm = ProceduralMemory(instruction="x")
    assert pm.advance_to("inspect recipe card", False, step=0, source="transient")
    assert not pm.advance_to("Inspect recipe card ", False, step=3, source="transient")
    assert pm.advance_to("pick up tomato from left plate and place it to bowl", False, step=9, source="t")
    assert [i.status for i in pm.plan.items] == ["done", "current"]
    pm.advance_to(None, True, step=20, source="t")
    assert pm.plan.is_complete and pm.current_text is None


def test_unread_user_messages() -> None:
    pm = ProceduralMemory(instruction="x")
    pm.tell("one")
    pm.tell("two")
    assert pm.take_unread() == ["one", "two"] and pm.take_unread() == []
    assert pm.user_messages == ["one", "two"]


def test_fact_hit_needs_every_fact_in_a_current_record() -> None:
    recs = [MemoryRecord(id=1, tags=["left_box"], text="holds a red block"),
            MemoryRecord(id=2, tags=["middle_box", "past"], text="held a blue ball")]
    assert fact_hit([{"left box", "red"}], recs)
    assert not fact_hit([{"left box", "red"}, {"middle box", "blue"}], recs)  # only a past record has it
    assert not fact_hit([{"right box"}], recs)
