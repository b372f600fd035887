"""The stand-in's reasoning on scripted requests: it answers from what a request carries.

Frames are flat images whose level selects a scripted perception reading (standin_helpers), so
each test states what the frames show and checks what a careful model would answer.
"""

from __future__ import annotations

import re

import pytest

from hime.schema import MemoryRecord, PlanItem, PlanList
from hime.sim.standin import Brain
from hime.vlm import prompts as P
from hime.vlm.protocol import parse_flat_reply, parse_planner_reply, parse_sentry_reply, parse_transient_reply
from standin_helpers import ScriptedEyes, frame, request

OS = ("Three boxes on the table hide one object each. Inspect every box, then put each object on the table "
      "into the box that holds an object of the same colour. Lily's favourite object is whatever ends up "
      "sharing a box with the green cylinder. Finally bring me my favourite object: put it on the plate.")
COUNT = "Read the recipe card and put the ingredients for 2 servings into the bowl, one at a time."
REARR = ("Put every toy on the table into the storage box. Later, when I ask, restore every toy to its "
         "original spot, except that the blue ball should go on the plate instead.")

SCRIPT = {
    1: {"front_objects": {"red block": "table", "blue ball": "table"}, "arm_home": True},
    2: {"wrist_place_kind": "box_interior", "wrist_objects": ["red block"], "wrist_over": "left box",
        "front_objects": {"red block": "table", "blue ball": "table"}},
    3: {"held": "red block", "wrist_place_kind": "box_interior", "wrist_objects": ["red block"],
        "front_objects": {"blue ball": "table"}},
    4: {"wrist_place_kind": "box_interior", "wrist_objects": ["red block"], "front_objects": {"blue ball": "table"}},
    5: {"front_objects": {"red block": "spot 1", "blue ball": "spot 3", "yellow duck": "spot 4"}, "arm_home": True},
    6: {"front_objects": {"tomato": "left plate", "cheese": "middle plate", "lettuce": "right plate"}},
    7: {"wrist_place_kind": "card", "recipe": {"tomato": 1, "cheese": 1, "lettuce": 1},
        "front_objects": {"tomato": "left plate", "cheese": "middle plate", "lettuce": "right plate"}},
    8: {"front_objects": {}, "arm_home": False},
    11: {"wrist_place_kind": "box_interior", "wrist_objects": ["blue ball"], "wrist_over": "middle box"},
    12: {"wrist_place_kind": "box_interior", "wrist_objects": ["green cylinder"], "wrist_over": "right box"},
    13: {"wrist_place_kind": "box_interior", "wrist_objects": ["blue ball"]},  # where? the front view cannot tell
    14: {"held": "purple block", "front_objects": {}},
    15: {"wrist_place_kind": "plate", "front_objects": {"purple block": "plate"}},
    16: {"wrist_place_kind": "plate", "front_objects": {"purple block": "plate"}, "arm_home": True},
    18: {"wrist_place_kind": "box_interior", "wrist_objects": ["red block", "yellow duck"], "wrist_over": "storage box"},
    17: {"wrist_place_kind": "card", "recipe": {"tomato": 1},  # a glimpse of the card in passing
         "front_objects": {"tomato": "left plate", "cheese": "middle plate", "lettuce": "right plate"}},
}


def task(instruction: str) -> P.TaskPrompt:
    return P.TaskPrompt(instruction=instruction, sentry_criteria=P.DEFAULT_SENTRY_CRITERIA)


def brain(miss: float = 0.0, seed: int = 3) -> Brain:
    return Brain(seed=seed, sentry_miss_rate=miss, eyes=ScriptedEyes(SCRIPT))


def plan(done: list[str], current: str | None = None, pending: tuple[str, ...] = ()) -> PlanList:
    items = [PlanItem(status="done", text=t) for t in done]
    if current:
        items.append(PlanItem(status="current", text=current))
    items += [PlanItem(status="pending", text=t) for t in pending]
    return PlanList(items=items)


def two_turns(b: Brain, instruction: str, pl: PlanList, codes: list[int], records: list[MemoryRecord],
              messages: tuple[str, ...] = (), modality: str = "mixed"):
    t1 = P.planner_turn1_messages(task(instruction), pl, list(messages), [frame(c) for c in codes],
                                  step=500, t=50.0, memory_size=len(records))
    r1 = b.answer(request(t1))
    reply1 = parse_planner_reply(r1)
    queries = [op.query for op in reply1.operations]
    wanted = [r for r in records if any(q and q.replace("_", " ") in " ".join(r.tags).replace("_", " ")
                                        for q in queries)]
    t2 = P.planner_turn2_messages(t1, r1, [("all", wanted)], {}, modality=modality)  # type: ignore[arg-type]
    reply2 = parse_planner_reply(b.answer(request(t2)))
    assert reply2.plan is not None
    return reply1, reply2


def lines(pl: PlanList, status: str) -> list[str]:
    return [i.text for i in pl.items if i.status == status]


INSPECTED = ["inspect left box", "inspect middle box", "inspect right box"]


def box_records() -> list[MemoryRecord]:
    return [
        MemoryRecord(id=1, tags=["left_box", "red_block", "contents"], text="The left box contains the red block."),
        MemoryRecord(id=2, tags=["middle_box", "blue_ball", "contents"], text="The middle box contains the blue ball."),
        MemoryRecord(id=3, tags=["right_box", "green_cylinder", "contents"],
                     text="The right box contains the green cylinder."),
    ]


# --------------------------------------------------------------------------------------------
# Planner


def test_turn1_queries_one_tag_each_and_no_plan() -> None:
    reply, _ = two_turns(brain(), OS, PlanList(), [1], [])
    assert reply.plan is None
    assert {op.type for op in reply.operations} == {"QUERY"}
    queries = [op.query for op in reply.operations]
    assert {"left_box", "middle_box", "right_box", "lily"} <= set(queries)
    assert all(q and " " not in q and "," not in q for q in queries)


def test_turn2_creates_the_observed_fact_with_its_frame_and_advances() -> None:
    _, reply = two_turns(brain(), OS, plan([], "inspect left box", tuple(INSPECTED[1:])), [1, 1, 2], [])
    creates = [op for op in reply.operations if op.type == "CREATE"]
    box = next(op for op in creates if "left_box" in op.tags)
    assert "red_block" in box.tags and 2 <= len(box.tags) <= 5
    assert "red block" in (box.text or "") and box.image_index == 3  # the frame that shows it
    assert reply.plan is not None
    assert lines(reply.plan, "done") == ["inspect left box"]
    assert lines(reply.plan, "current") == ["inspect middle box"]


def test_not_done_subtask_stays_current() -> None:
    _, reply = two_turns(brain(), OS, plan([], "inspect left box"), [1, 1], [])
    assert reply.plan is not None and lines(reply.plan, "current") == ["inspect left box"]
    assert not [op for op in reply.operations if op.type == "CREATE" and "left_box" in op.tags]


def test_sorting_follows_remembered_contents_and_waits_for_the_favourite() -> None:
    pl = plan(INSPECTED, "pick up red block from table and place it to left box")
    _, reply = two_turns(brain(), OS, pl, [1, 3, 4], box_records())
    assert reply.plan is not None
    assert lines(reply.plan, "done")[-1] == "pick up red block from table and place it to left box"
    assert lines(reply.plan, "current") == ["pick up blue ball from table and place it to middle box"]
    assert lines(reply.plan, "pending") == ["reset"]  # nothing shares the green cylinder's box yet
    assert not [op for op in reply.operations if op.type in ("UPDATE", "DELETE")]


def test_human_change_marks_the_old_record_past_and_creates_the_new_fact() -> None:
    pl = plan([*INSPECTED, "pick up red block from table and place it to left box",
               "pick up blue ball from table and place it to middle box"], "reset")
    said = ("I just put a purple block into the right box.",)
    _, reply = two_turns(brain(), OS, pl, [8, 8], box_records(), said)
    updates = [op for op in reply.operations if op.type == "UPDATE"]
    assert [op.id for op in updates] == [3]
    assert "past" in updates[0].tags and (updates[0].text or "").startswith("(past)")
    new = [op for op in reply.operations if op.type == "CREATE" and "right_box" in op.tags]
    assert len(new) == 1 and "purple block" in (new[0].text or "") and "green cylinder" in (new[0].text or "")
    assert reply.plan is not None
    assert lines(reply.plan, "current")[-1] == "pick up purple block from right box and place it to plate"


def test_a_new_round_makes_remembered_contents_past_and_inspects_again() -> None:
    said = ("A new round starts: I have changed what is in the boxes and on the table.",)
    table = MemoryRecord(id=4, tags=["table", "table_objects", "red_block"],
                         text="At the start the table held the red block and the blue ball (outside the boxes).")
    _, reply = two_turns(brain(), OS, PlanList(), [1], [*box_records(), table], said)
    updates = {op.id: op for op in reply.operations if op.type == "UPDATE"}
    assert set(updates) == {1, 2, 3, 4}
    assert all("past" in op.tags and (op.text or "").startswith("(past)") for op in updates.values())
    assert reply.plan is not None and lines(reply.plan, "current") == ["inspect left box"]
    # later in the round the plan is under way: new records are current, nothing is made past again
    fresh = MemoryRecord(id=5, tags=["left_box", "blue_ball", "contents"], text="The left box contains the blue ball.")
    past = [r.model_copy(update={"tags": [*r.tags, "past"], "text": f"(past) {r.text}"}) for r in box_records()]
    _, later = two_turns(brain(), OS, plan(["inspect left box"], "inspect middle box"), [1, 1], [*past, fresh], said)
    assert not [op for op in later.operations if op.type == "UPDATE"]
    assert later.plan is not None and lines(later.plan, "current") == ["inspect middle box"]


def test_without_the_announcement_remembered_contents_stand() -> None:
    _, reply = two_turns(brain(), OS, PlanList(), [1], box_records())
    assert not [op for op in reply.operations if op.type == "UPDATE"]
    assert reply.plan is not None and not [t for t in lines(reply.plan, "current") if t.startswith("inspect")]


def test_plans_an_inspection_when_memory_lacks_a_fact() -> None:
    pl = plan(INSPECTED, "pick up red block from table and place it to left box")
    records = box_records()[1:]  # the left box's record was lost
    _, reply = two_turns(brain(), OS, pl, [1, 1], records)
    assert reply.plan is not None
    assert lines(reply.plan, "current") == ["inspect left box"]


def test_duplicates_are_deleted() -> None:
    records = [*box_records(), MemoryRecord(id=9, tags=["left_box", "red_block", "contents"],
                                            text="The left box contains the red block.")]
    _, reply = two_turns(brain(), OS, plan(INSPECTED, "pick up red block from table and place it to left box"),
                         [1], records)
    assert [(op.type, op.id) for op in reply.operations if op.type == "DELETE"] == [("DELETE", 9)]


RECIPE = MemoryRecord(id=4, tags=["recipe", "recipe_card", "per_serving"],
                      text="The recipe card asks, per serving: 1 tomato, 1 cheese, 1 lettuce.")
PICK_TOMATO = "pick up tomato from left plate and place it to bowl"


def test_counting_reads_the_recipe_card_into_memory() -> None:
    _, reply = two_turns(brain(), COUNT, plan([], "inspect recipe card"), [6, 7], [])
    create = next(op for op in reply.operations if op.type == "CREATE" and "recipe" in op.tags)
    assert "1 tomato" in (create.text or "") and create.image_index == 2
    assert reply.plan is not None
    assert lines(reply.plan, "current") == [PICK_TOMATO]
    assert len(lines(reply.plan, "pending")) == 5  # 2 servings of 3 ingredients, one at a time


def test_counting_counts_progress_and_applies_a_substitution() -> None:
    pl = plan(["inspect recipe card", PICK_TOMATO, PICK_TOMATO], "pick up cheese from middle plate and place it to bowl")
    said = ("I don't like lettuce any more: use cheese instead of lettuce.",)
    _, reply = two_turns(brain(), COUNT, pl, [6, 6], [RECIPE], said)
    assert reply.plan is not None
    todo = lines(reply.plan, "current") + lines(reply.plan, "pending")
    assert todo == ["pick up cheese from middle plate and place it to bowl"] * 4
    progress = [op for op in reply.operations if "bowl" in op.tags]
    assert progress and "2 tomato" in (progress[0].text or "")


def test_counting_one_more_serving() -> None:
    pl = plan(["inspect recipe card", PICK_TOMATO], "pick up cheese from middle plate and place it to bowl")
    _, reply = two_turns(brain(), COUNT.replace("2 servings", "1 serving"), pl, [6], [RECIPE],
                         ("Please make it one more serving.",))
    assert reply.plan is not None
    todo = lines(reply.plan, "current") + lines(reply.plan, "pending")
    assert todo.count(PICK_TOMATO) == 1 and len(todo) == 5  # 6 in all, one tomato already in


def test_counting_without_the_recipe_in_memory_reinspects() -> None:
    pl = plan(["inspect recipe card", PICK_TOMATO], "pick up cheese from middle plate and place it to bowl")
    _, reply = two_turns(brain(), COUNT, pl, [6], [])
    assert reply.plan is not None and lines(reply.plan, "current") == ["inspect recipe card"]


def test_rearrangement_remembers_the_first_layout() -> None:
    _, reply = two_turns(brain(), REARR, PlanList(), [5, 5], [])
    layout = [op for op in reply.operations if op.type == "CREATE" and "original_layout" in op.tags]
    assert sorted(op.text or "" for op in layout) == [
        "Originally the blue ball was on spot 3 (before anything was moved).",
        "Originally the red block was on spot 1 (before anything was moved).",
        "Originally the yellow duck was on spot 4 (before anything was moved).",
    ]
    assert all(op.image_index == 1 for op in layout)
    assert reply.plan is not None
    assert lines(reply.plan, "current") == ["pick up red block from spot 1 and place it to storage box"]


def _layout() -> list[MemoryRecord]:
    return [MemoryRecord(id=i, tags=[t.replace(" ", "_"), s.replace(" ", "_"), "original_layout"],
                         text=f"Originally the {t} was on {s}.")
            for i, (t, s) in enumerate([("red block", "spot 1"), ("blue ball", "spot 3"), ("yellow duck", "spot 4")], 1)]


COLLECTED = [f"pick up {t} from {s} and place it to storage box"
             for t, s in [("red block", "spot 1"), ("blue ball", "spot 3"), ("yellow duck", "spot 4")]]


def test_rearrangement_waits_for_the_user_then_restores_from_memory() -> None:
    _, waiting = two_turns(brain(), REARR, plan(COLLECTED), [8, 8, 8], _layout())
    assert waiting.plan is not None and lines(waiting.plan, "current") == ["reset"]
    _, reply = two_turns(brain(), REARR, plan(COLLECTED, "reset"), [8], _layout(), ("Now put everything back.",))
    assert reply.plan is not None
    todo = lines(reply.plan, "current") + lines(reply.plan, "pending")
    assert todo == [
        "pick up red block from storage box and place it to spot 1",
        "pick up blue ball from storage box and place it to plate",
        "pick up yellow duck from storage box and place it to spot 4",
    ]


def test_rearrangement_without_memory_guesses_the_spots() -> None:
    said = ("Now put everything back.",)
    guesses = set()
    for seed in range(6):
        _, reply = two_turns(brain(seed=seed), REARR, plan(COLLECTED, "reset"), [8], [], said)
        assert reply.plan is not None
        todo = lines(reply.plan, "current") + lines(reply.plan, "pending")
        assert "pick up blue ball from storage box and place it to plate" in todo  # the instruction says so
        guesses.add(tuple(todo))
        notes = [i.note for i in reply.plan.items if i.status != "done"]
        assert notes.count("original spot not remembered: guess") == 2
    assert len(guesses) > 1  # a guess, not knowledge


def test_image_only_memory_reads_tags() -> None:
    pl = plan(INSPECTED, "pick up red block from table and place it to left box")
    _, reply = two_turns(brain(), OS, pl, [1, 3, 4], box_records(), modality="image_only")
    assert reply.plan is not None
    assert lines(reply.plan, "current") == ["pick up blue ball from table and place it to middle box"]


def test_retry_after_protocol_error_answers_the_same_turn() -> None:
    b = brain()
    t1 = P.planner_turn1_messages(task(OS), plan([], "inspect left box"), [], [frame(2)], step=1, t=0.1, memory_size=0)
    r1 = b.answer(request(t1))
    t2 = P.planner_turn2_messages(t1, r1, [], {})
    retry = [*t2, {"role": "assistant", "content": "garbage"}, P.retry_message("no <plan_list>")]
    reply = parse_planner_reply(b.answer(request(retry)))
    assert reply.plan is not None and lines(reply.plan, "current") == ["inspect middle box"]


def test_single_turn_planner_has_no_memory_ops() -> None:
    msgs = P.planner_single_messages(task(OS), plan([], "inspect left box"), [], [frame(2)], step=1, t=0.1)
    reply = parse_planner_reply(brain().answer(request(msgs)))
    assert reply.operations == [] and reply.plan is not None
    assert lines(reply.plan, "current") == ["inspect middle box"]


# --------------------------------------------------------------------------------------------
# Sentry


def sentry(b: Brain, subtask: str, codes: list[int]) -> bool:
    msgs = P.sentry_messages(subtask, [frame(c) for c in codes], P.DEFAULT_SENTRY_CRITERIA)
    return parse_sentry_reply(b.answer(request(msgs))).done


def test_sentry_judges_from_the_frames() -> None:
    b = brain()
    assert sentry(b, "inspect left box", [1, 2, 2, 2])  # a steady look into the interior
    assert not sentry(b, "inspect left box", [1, 2])  # a glimpse on the way down is not yet an inspection
    assert not sentry(b, "inspect left box", [2, 2, 2, 1])  # looked away again
    assert not sentry(b, "inspect middle box", [1, 2, 2, 2])  # the wrist is over the left box
    assert not sentry(b, "inspect left box", [1, 1])
    assert sentry(b, "pick up red block from table and place it to left box", [1, 3, 4, 4, 4])
    # a same-coloured object may be in the box already: a sight while the arm moves is no proof
    assert not sentry(b, "pick up red block from table and place it to left box", [1, 3, 4])
    assert not sentry(b, "pick up red block from table and place it to left box", [1, 3])
    assert sentry(b, "reset", [8, 1]) and not sentry(b, "reset", [1, 8])
    assert not sentry(b, "dance a little", [1, 2])


def test_sentry_miss_rate_is_seeded_and_deterministic() -> None:
    assert not sentry(brain(miss=1.0), "inspect left box", [1, 2, 2, 2])
    b = brain(miss=0.5)
    answers = [sentry(b, "inspect left box", [1] * k + [2, 2, 2]) for k in range(1, 41)]
    assert answers == [sentry(b, "inspect left box", [1] * k + [2, 2, 2]) for k in range(1, 41)]
    assert 8 <= sum(answers) <= 32


def test_sentry_miss_rate_validated() -> None:
    with pytest.raises(ValueError):
        Brain(sentry_miss_rate=1.5)


# --------------------------------------------------------------------------------------------
# baselines


def test_transient_moves_on_from_what_the_current_frame_shows() -> None:
    msgs = P.transient_messages(task(OS), "inspect left box", [], frame(2))
    reply = parse_transient_reply(brain().answer(request(msgs)))
    assert reply.plan is not None and reply.plan.current is not None
    assert reply.plan.current.text == "inspect middle box"
    first = parse_transient_reply(brain().answer(request(P.transient_messages(task(OS), None, [], frame(1)))))
    assert first.plan is not None and first.plan.current is not None
    assert first.plan.current.text == "inspect left box"


def test_flat_memory_nominates_informative_frames_and_uses_keyframes() -> None:
    msgs = P.flat_messages(task(OS), plan([], "inspect left box"), [], [frame(1), frame(2), frame(1)], [])
    reply = parse_flat_reply(brain().answer(request(msgs)))
    assert reply.keyframes == [2]
    assert reply.plan is not None and reply.plan.current is not None
    assert reply.plan.current.text == "inspect middle box"
    # later, the keyframes still tell it what the boxes hold
    later = plan(INSPECTED, "pick up red block from table and place it to left box")
    msgs = P.flat_messages(task(OS), later, [], [frame(1), frame(3), frame(4)], [frame(2), frame(11), frame(12)])
    reply = parse_flat_reply(brain().answer(request(msgs)))
    assert reply.plan is not None and reply.plan.current is not None
    assert reply.plan.current.text == "pick up blue ball from table and place it to middle box"
    # without the middle box's keyframe it must look again
    msgs = P.flat_messages(task(OS), later, [], [frame(1), frame(3), frame(4)], [frame(2), frame(12)])
    reply = parse_flat_reply(brain().answer(request(msgs)))
    assert reply.plan is not None and reply.plan.current is not None
    assert reply.plan.current.text == "inspect middle box"


def test_unknown_prompt_gets_plain_text() -> None:
    out = brain().answer(request([{"role": "user", "content": "hello"}]))
    assert "stand-in" in out


def test_remembered_user_words_count_when_the_prompt_no_longer_has_them() -> None:
    said = MemoryRecord(id=7, tags=["user", "preference"], text='User said: "Please make it one more serving."')
    pl = plan(["inspect recipe card", PICK_TOMATO], "pick up cheese from middle plate and place it to bowl")
    instruction = COUNT.replace("2 servings", "1 serving")
    _, reply = two_turns(brain(), instruction, pl, [6], [RECIPE, said])
    assert reply.plan is not None
    assert len(lines(reply.plan, "current") + lines(reply.plan, "pending")) == 5
    _, forgot = two_turns(brain(), instruction, pl, [6], [RECIPE])
    assert forgot.plan is not None
    assert len(lines(forgot.plan, "current") + lines(forgot.plan, "pending")) == 2


def test_an_instruction_of_no_known_family_is_followed_literally() -> None:
    instruction = "Inspect the left plate, then pick up the red block from spot 1 and put it onto the plate."
    _, reply = two_turns(brain(), instruction, PlanList(), [1], [])
    assert reply.plan is not None
    assert [i.text for i in reply.plan.items] == [
        "inspect left plate", "pick up red block from spot 1 and place it to plate"]


def test_first_call_remembers_what_lies_on_the_table() -> None:
    _, reply = two_turns(brain(), OS, PlanList(), [1], [])
    table = [op for op in reply.operations if op.type == "CREATE" and "table_objects" in op.tags]
    assert len(table) == 1 and "blue ball" in (table[0].text or "") and table[0].image_index == 1


def test_delivery_judged_from_a_sample_over_the_subtask() -> None:
    """The Planner's frames are spread over the subtask: carried early, on the plate at the end."""
    pl = plan([*INSPECTED, "pick up red block from table and place it to left box",
               "pick up blue ball from table and place it to middle box"],
              "pick up purple block from right box and place it to plate")
    said = ("I just put a purple block into the right box.",)
    _, reply = two_turns(brain(), OS, pl, [12, 14, 14, 15, 16], box_records(), said)
    assert reply.plan is not None and reply.plan.is_complete


def test_sentry_needs_a_resting_arm_when_it_cannot_tell_which_box() -> None:
    b = brain()
    assert not sentry(b, "inspect middle box", [1, 2, 13])  # leaving a box looks the same
    assert sentry(b, "inspect middle box", [1, 13, 13, 13])  # hovering over an interior


def test_a_user_record_mentioning_the_original_spot_is_a_preference() -> None:
    from hime.sim.standin.facts import read_record

    rec = MemoryRecord(id=1, tags=["user", "preference"],
                       text='User said: "Later restore every toy to its original spot."')
    fact = read_record(rec)
    assert fact is not None and fact.kind == "pref"


def test_a_glimpse_of_the_card_does_not_overwrite_the_remembered_recipe() -> None:
    pl = plan(["inspect recipe card", PICK_TOMATO], "pick up cheese from middle plate and place it to bowl")
    _, reply = two_turns(brain(), COUNT, pl, [6, 17, 6], [RECIPE])
    assert not [op for op in reply.operations if op.type in ("UPDATE", "CREATE") and "recipe" in op.tags]
    assert reply.plan is not None
    assert len(lines(reply.plan, "current") + lines(reply.plan, "pending")) == 5


def test_transient_asked_to_put_back_looks_into_the_storage_box_then_guesses() -> None:
    said = ["Now put everything back."]
    first = parse_transient_reply(brain().answer(request(P.transient_messages(task(REARR), "reset", said, frame(8)))))
    assert first.plan is not None and first.plan.current is not None
    assert first.plan.current.text == "inspect storage box"
    msgs = P.transient_messages(task(REARR), "inspect storage box", said, frame(18))
    nxt = parse_transient_reply(brain().answer(request(msgs)))
    assert nxt.plan is not None and nxt.plan.current is not None
    assert re.match(r"pick up (red block|yellow duck) from storage box and place it to spot \d", nxt.plan.current.text)


def test_a_pick_the_user_made_unneeded_is_dropped_not_counted() -> None:
    """The user drops the ingredient whose pick is under way (frames: not finished): the pick is
    no longer wanted, and it must not become a [done] line that later turns count as in the bowl."""
    cheese = "pick up cheese from middle plate and place it to bowl"
    lettuce = "pick up lettuce from right plate and place it to bowl"
    pl = plan(["inspect recipe card", PICK_TOMATO, PICK_TOMATO, cheese, cheese, lettuce], lettuce)
    said = ("I don't like lettuce any more: use cheese instead of lettuce.",)
    _, reply = two_turns(brain(), COUNT, pl, [6, 6], [RECIPE], said)
    assert reply.plan is not None
    assert lines(reply.plan, "done").count(lettuce) == 1  # the one seen done, not the one under way
    assert lines(reply.plan, "current") + lines(reply.plan, "pending") == [cheese]
    progress = [op for op in reply.operations if "bowl" in op.tags]
    assert progress and "1 lettuce" in (progress[0].text or "") and "2 cheese" in (progress[0].text or "")
