"""The prompts carry the task's parts, number their frames, and drop what a modality leaves out."""

from __future__ import annotations

import numpy as np
import pytest

from hime.schema import MemoryRecord, PlanList
from hime.vlm import prompts as P

TASK = P.TaskPrompt(
    instruction="Three boxes on the table hide one object each. Inspect every box.",
    sentry_criteria="- **Inspect:** done when the wrist view shows a ZEBRA-CRITERION {braces}.",
    tag_examples="1. **OBJECT TAGS:** `quokka_tag`, `left_box`.",
)
PLAN = PlanList.from_texts(["inspect left box", "inspect middle box", "reset"], done=1)


def frames(n: int) -> list[np.ndarray]:
    return [np.full((8, 16, 3), 10 * k, np.uint8) for k in range(n)]


def texts(message: dict) -> str:
    content = message["content"]
    if isinstance(content, str):
        return content
    return "\n".join(p["text"] for p in content if p["type"] == "text")


def images(message: dict) -> list[np.ndarray]:
    content = message["content"]
    return [] if isinstance(content, str) else [p["image"] for p in content if p["type"] == "image"]


def test_sentry_has_criteria_and_only_the_subtask() -> None:
    msgs = P.sentry_messages("inspect middle box", frames(3), TASK.sentry_criteria)
    assert msgs[0]["role"] == "system"
    assert "ZEBRA-CRITERION {braces}" in msgs[0]["content"]
    assert "<status>" in msgs[0]["content"]
    user = texts(msgs[1])
    assert "CURRENT SUBTASK: inspect middle box" in user
    assert "inspect left box" not in user  # the Sentry never sees the plan (prototype bug #7)
    assert [int(i[0, 0, 0]) for i in images(msgs[1])] == [0, 10, 20]
    assert "Frame 3:" in user and "Frame 4:" not in user


def test_sentry_needs_frames() -> None:
    with pytest.raises(ValueError):
        P.sentry_messages("reset", [], "x")


def test_turn1_renders_instruction_plan_messages_and_numbered_frames() -> None:
    msgs = P.planner_turn1_messages(TASK, PLAN, ["I just put a red block into the left box."], frames(4),
                                    step=420, t=42.0, memory_size=7)
    sys = msgs[0]["content"]
    assert "quokka_tag" in sys and "toy_duck" not in sys  # task vocabulary replaces the paper's
    assert "TWO-TURN" in sys and "{{" not in sys
    user = texts(msgs[1])
    assert TASK.instruction in user
    assert "[done] inspect left box\n[current] inspect middle box\n[pending] reset" in user
    assert '"I just put a red block into the left box."' in user
    assert "step 420" in user and "7 record(s)" in user
    assert P.TURN1_HEADING in user
    # each image is preceded by its number
    content = msgs[1]["content"]
    for k in range(1, 5):
        i = next(j for j, p in enumerate(content) if p["type"] == "text" and p["text"] == f"Frame {k}:")
        assert content[i + 1]["type"] == "image"
        assert int(content[i + 1]["image"][0, 0, 0]) == 10 * (k - 1)


def test_default_tag_examples_and_empty_plan() -> None:
    task = P.TaskPrompt(instruction="x", sentry_criteria="y")
    msgs = P.planner_turn1_messages(task, PlanList(), [], frames(1), step=0, t=0.0, memory_size=0)
    assert "toy_duck" in msgs[0]["content"]
    assert P.EMPTY_PLAN in texts(msgs[1]) and P.NO_MESSAGES in texts(msgs[1])


def records() -> list[MemoryRecord]:
    return [
        MemoryRecord(id=3, tags=["left_box", "red_block"], text="left box holds the red block"),
        MemoryRecord(id=5, tags=["lily", "prefers"], text="Lily likes whatever is in the box with the blue ball"),
    ]


@pytest.mark.parametrize("modality", ["mixed", "text_only", "image_only"])
def test_turn2_results_and_modalities(modality: str) -> None:
    t1 = P.planner_turn1_messages(TASK, PLAN, [], frames(2), step=1, t=0.1, memory_size=2)
    r = records()
    imgs = {3: np.full((8, 16, 3), 200, np.uint8), 5: np.full((8, 16, 3), 201, np.uint8)}
    msgs = P.planner_turn2_messages(t1, "<summary>q</summary>", [("left_box", [r[0]]), ("red_block", [r[0], r[1]])],
                                    imgs, modality=modality)  # type: ignore[arg-type]
    assert msgs[: len(t1)] == t1
    assert msgs[len(t1)] == {"role": "assistant", "content": "<summary>q</summary>"}
    user = texts(msgs[-1])
    assert P.TURN2_HEADING in user
    assert 'Query 1: "left_box" -> 1 record(s)' in user and 'Query 2: "red_block" -> 2 record(s)' in user
    assert user.index("id 3") < user.index("id 5")
    assert "left_box, red_block" in user
    got = images(msgs[-1])
    if modality == "text_only":
        assert got == [] and "IMG#" not in user
    else:
        # record 3 appears in two queries but is attached once
        assert [int(g[0, 0, 0]) for g in got] == [200, 201]
        assert "image: IMG#1" in user and "IMG#2 (record 5):" in user and "IMG#3" not in user
    assert ("left box holds the red block" in user) == (modality != "image_only")


def test_turn2_rejects_unknown_modality() -> None:
    with pytest.raises(ValueError):
        P.planner_turn2_messages([], "", [], {}, modality="smell")  # type: ignore[arg-type]


def test_single_transient_flat_and_retry() -> None:
    single = P.planner_single_messages(TASK, PLAN, [], frames(2), step=5, t=0.5)
    assert P.SINGLE_MARKER in single[0]["content"] and "CRUD" not in single[0]["content"]
    assert P.SINGLE_HEADING in texts(single[1]) and len(images(single[1])) == 2

    tr = P.transient_messages(TASK, "inspect left box", ["hello"], frames(1)[0])
    assert "<is_complete>" in tr[0]["content"]
    assert "SUBTASK BEING EXECUTED: inspect left box" in texts(tr[1]) and len(images(tr[1])) == 1
    assert "(none yet)" in texts(P.transient_messages(TASK, None, [], frames(1)[0])[1])

    fl = P.flat_messages(TASK, PLAN, [], frames(3), frames(2))
    assert "keyframe_positions" in fl[0]["content"]
    ft = texts(fl[1])
    assert "Keyframe 2:" in ft and "Recent frame 3:" in ft and "Keyframe 3:" not in ft
    assert len(images(fl[1])) == 5

    retry = P.retry_message("no <plan_list> element")
    assert retry["role"] == "user" and "no <plan_list> element" in retry["content"]


def test_image_part_rejects_non_images() -> None:
    with pytest.raises(ValueError):
        P.sentry_messages("reset", [np.zeros((4, 4), np.uint8)], "x")


def test_fill_requires_every_slot() -> None:
    with pytest.raises(KeyError):
        P.fill("a {{b}} c")
