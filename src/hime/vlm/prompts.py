"""The Sentry and Planner prompts (the paper's appendix) and the chat messages built from them.

Templates live as package data (`hime/vlm/prompts/*.md`) so a researcher can read and diff them
without reading code; the task-specific parts (Sentry criteria, tag vocabulary, instruction) come
from the caller, because the prototype hard-coded them per task and could not be reused
(research notes, issue 10). Every frame is announced in the text ("Frame 3:") right before its
image so that `<image_path>3</image_path>` in a reply means something the model could see.

The stand-in VLM recognises which prompt it got from the headings written here (`ROLE_MARKERS`,
`TURN1_HEADING`, ...), so they are constants shared with it rather than repeated literals.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from functools import cache
from importlib import resources
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel

from hime.schema import MemoryRecord, PlanList

Modality = Literal["mixed", "text_only", "image_only"]

DEFAULT_TAG_EXAMPLES = (
    "1. **OBJECT TAGS:** `toy_duck`, `snack_package`, `left_box`.\n"
    "2. **LOCATION TAGS:** `table`, `shelf`, `inside_left_box`.\n"
    "3. **USER_PREFERENCE TAGS:** `user`, `lily`, `likes`, `prefers`."
)
"""The paper's own tag examples, used when a task supplies none."""

DEFAULT_SENTRY_CRITERIA = (
    "- **Inspect:** done when the robot arm is above or extended into the box, and the wrist view shows "
    "the content and the black background of the box.\n"
    "- **Pick & Place:** done when the object has been successfully released at the destination or you "
    "observe that the robot arm is above a box and see its black background.\n"
    "- **Reset:** done when the robot arm is in the home pose: in both images, the arm is aligned parallel "
    "to the rail, the gripper is open and facing downwards towards the table.\n"
    "- The interior bottom surface of the box is lined with a black background to enhance contrast for detection."
)
"""The paper's Sentry criteria, for callers whose task supplies none."""

# Headings the stand-in server keys on (keep them in sync with the templates).
SENTRY_MARKER = "EXECUTION OBSERVER"
PLANNER_MARKER = "You are the **PLANNER**"
SINGLE_MARKER = "You have NO external memory"
TRANSIENT_MARKER = "<is_complete>"
FLAT_MARKER = "keyframe_positions"
TURN1_HEADING = "# TURN 1 (QUERY-only)"
TURN2_HEADING = "# TURN 2 (REFINE + CRUD)"
SINGLE_HEADING = "# PLANNING REQUEST"
RETRY_HEADING = "# YOUR PREVIOUS REPLY COULD NOT BE USED"
SUBTASK_LABEL = "CURRENT SUBTASK:"
INSTRUCTION_LABEL = "USER INSTRUCTION:"
USER_MESSAGES_LABEL = "USER MESSAGES (oldest first):"
PLAN_LABEL = "CURRENT PLAN LIST:"
EMPTY_PLAN = "(empty: no plan yet)"
NO_MESSAGES = "(none)"


class TaskPrompt(BaseModel):
    """What a task tells the prompts: the instruction, how to judge completion, its tag vocabulary."""

    instruction: str
    sentry_criteria: str
    tag_examples: str = ""


# --------------------------------------------------------------------------------------------
# templates


@cache
def template(name: str) -> str:
    """A template file's text (cached: the files are package data and never change at run time)."""
    return resources.files("hime.vlm").joinpath("prompts").joinpath(f"{name}.md").read_text(encoding="utf-8")


_SLOT_RE = re.compile(r"\{\{(\w+)\}\}")


def fill(text: str, **slots: str) -> str:
    """Replace `{{name}}` slots; a slot left unfilled is a bug in the caller, so it raises.

    Not `str.format`: the templates are full of XML and the criteria a task supplies may contain
    braces.
    """

    def sub(match: re.Match[str]) -> str:
        key = match.group(1)
        if key not in slots:
            raise KeyError(f"prompt slot {{{{{key}}}}} not supplied")
        return slots[key]

    return _SLOT_RE.sub(sub, text)


def sentry_system(criteria: str) -> str:
    return fill(template("sentry"), criteria=criteria.strip())


def planner_system(task: TaskPrompt) -> str:
    return fill(
        template("planner"),
        common=template("planner_common").strip(),
        tag_examples=(task.tag_examples.strip() or DEFAULT_TAG_EXAMPLES),
        plan_format=fill(template("planner_plan_format"), turn_note=", TURN 2").strip(),
    )


def planner_single_system() -> str:
    return fill(
        template("planner_single"),
        common=template("planner_common").strip(),
        plan_format=fill(template("planner_plan_format"), turn_note="").strip(),
    )


# --------------------------------------------------------------------------------------------
# message parts


def text_part(text: str) -> dict[str, Any]:
    return {"type": "text", "text": text}


def image_part(image: np.ndarray) -> dict[str, Any]:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3:
        shape = getattr(image, "shape", None)
        raise ValueError(f"an image part needs an HxWx3 array, got {type(image).__name__} {shape}")
    return {"type": "image", "image": image}


def system(text: str) -> dict[str, Any]:
    return {"role": "system", "content": text}


def numbered_frames(frames: Sequence[np.ndarray], label: str = "Frame") -> list[dict[str, Any]]:
    """`label k:` text before each image, k from 1, so replies can cite images by number."""
    parts: list[dict[str, Any]] = []
    for k, frame in enumerate(frames, start=1):
        parts.append(text_part(f"{label} {k}:"))
        parts.append(image_part(frame))
    return parts


def render_plan(plan: PlanList | None) -> str:
    return plan.render() if plan is not None and plan.items else EMPTY_PLAN


def render_user_messages(messages: Sequence[str]) -> str:
    if not messages:
        return NO_MESSAGES
    return "\n".join(f'- "{m.strip()}"' for m in messages)


def _context(task: TaskPrompt, plan: PlanList | None, user_messages: Sequence[str]) -> str:
    return (
        f"{INSTRUCTION_LABEL}\n{task.instruction.strip()}\n\n"
        f"{USER_MESSAGES_LABEL}\n{render_user_messages(user_messages)}\n\n"
        f"{PLAN_LABEL}\n{render_plan(plan)}"
    )


def _frames_intro(n: int) -> str:
    if n == 0:
        return "IMAGES: none in this request."
    return (
        f"IMAGES: {n} combined frame(s) from the current subtask, oldest first, numbered Frame 1..{n} "
        "(use these numbers in <image_path>)."
    )


# --------------------------------------------------------------------------------------------
# Sentry


def sentry_messages(subtask: str, frames: Sequence[np.ndarray], criteria: str) -> list[dict[str, Any]]:
    """The Sentry sees only the current subtask (not the plan: prototype bug #7) and recent frames."""
    if not frames:
        raise ValueError("the Sentry needs at least one frame")
    parts = [
        text_part(f"{SUBTASK_LABEL} {subtask.strip()}\n\nRECENT FRAMES ({len(frames)}, oldest first):"),
        *numbered_frames(frames),
        text_part("Has the CURRENT subtask been completed? Answer in the REQUIRED OUTPUT FORMAT."),
    ]
    return [system(sentry_system(criteria)), {"role": "user", "content": parts}]


# --------------------------------------------------------------------------------------------
# Planner, two turns


def planner_turn1_messages(
    task: TaskPrompt,
    plan: PlanList,
    user_messages: Sequence[str],
    frames: Sequence[np.ndarray],
    *,
    step: int,
    t: float,
    memory_size: int,
) -> list[dict[str, Any]]:
    """Turn 1 asks for QUERY operations only and an empty plan list."""
    head = (
        f"{TURN1_HEADING}\n\n{_context(task, plan, user_messages)}\n\n"
        f"CURRENT TIME: step {step}, t = {t:.1f} s\n"
        f"MEMORY: {memory_size} record(s) stored.\n\n{_frames_intro(len(frames))}"
    )
    tail = (
        "Now answer TURN 1: QUERY operations only (one tag per query) for everything you need to "
        "know from memory; NO CREATE/UPDATE/DELETE; leave <plan_list> EMPTY."
    )
    parts = [text_part(head), *numbered_frames(frames), text_part(tail)]
    return [system(planner_system(task)), {"role": "user", "content": parts}]


def render_record(record: MemoryRecord, image_ref: str | None, modality: Modality) -> str:
    """One query-result line; the text is dropped for image-only memory, the image for text-only."""
    fields = [f"id {record.id}", f"tags: {', '.join(record.tags) or '-'}"]
    if modality != "image_only":
        fields.append(f"text: {record.text}")
    if image_ref is not None:
        fields.append(f"image: {image_ref}")
    return "  - " + " | ".join(fields)


def planner_turn2_messages(
    turn1: list[dict[str, Any]],
    turn1_reply: str,
    results: Sequence[tuple[str, Sequence[MemoryRecord]]],
    record_images: Mapping[int, np.ndarray],
    *,
    modality: Modality = "mixed",
) -> list[dict[str, Any]]:
    """Turn 2: the turn-1 conversation, the model's reply, and the query results with record images.

    A record's image is attached once (at its first appearance) as `IMG#k`; `record_images` is
    keyed by record id. Text-only memory attaches no images; image-only memory shows no texts.
    """
    if modality not in ("mixed", "text_only", "image_only"):
        raise ValueError(f"unknown memory modality {modality!r}")
    anchors: dict[int, str] = {}
    attached: list[tuple[str, int, np.ndarray]] = []
    lines = [TURN2_HEADING, "", "QUERY RESULTS (records retrieved from MEMORY):"]
    if not results:
        lines.append("(no queries were issued)")
    for q, (query, records) in enumerate(results, start=1):
        lines.append(f'Query {q}: "{query}" -> {len(records)} record(s)')
        for record in records:
            ref = None
            if modality != "text_only" and record.id in record_images:
                if record.id not in anchors:
                    anchors[record.id] = f"IMG#{len(anchors) + 1}"
                    attached.append((anchors[record.id], record.id, record_images[record.id]))
                ref = anchors[record.id]
            lines.append(render_record(record, ref, modality))
    parts = [text_part("\n".join(lines))]
    if attached:
        parts.append(
            text_part(
                "\nATTACHED RECORD IMAGES (memory images; <image_path> still refers to the Frame numbers of Turn 1):"
            )
        )
        for ref, rid, image in attached:
            parts.append(text_part(f"{ref} (record {rid}):"))
            parts.append(image_part(image))
    parts.append(
        text_part(
            "\nNow answer TURN 2: CREATE/UPDATE/DELETE operations based on the query results and the frames "
            "(CREATE records for newly observed facts, with <image_path> = the Frame that shows it), then the "
            "finalized <plan_list>."
        )
    )
    return [*turn1, {"role": "assistant", "content": turn1_reply}, {"role": "user", "content": parts}]


# --------------------------------------------------------------------------------------------
# Planner without contextual memory, and the baselines


def planner_single_messages(
    task: TaskPrompt,
    plan: PlanList,
    user_messages: Sequence[str],
    frames: Sequence[np.ndarray],
    *,
    step: int,
    t: float,
) -> list[dict[str, Any]]:
    """One turn, plan only: for methods that keep no contextual memory."""
    head = (
        f"{SINGLE_HEADING}\n\n{_context(task, plan, user_messages)}\n\n"
        f"CURRENT TIME: step {step}, t = {t:.1f} s\n\n{_frames_intro(len(frames))}"
    )
    tail = "Now give the finalized <plan_list> (leave <memory_operations> empty)."
    parts = [text_part(head), *numbered_frames(frames), text_part(tail)]
    return [system(planner_single_system()), {"role": "user", "content": parts}]


def transient_messages(
    task: TaskPrompt, current_subtask: str | None, user_messages: Sequence[str], frame: np.ndarray
) -> list[dict[str, Any]]:
    """The transient-memory baseline: the current frame only, one subtask out."""
    head = (
        f"{INSTRUCTION_LABEL}\n{task.instruction.strip()}\n\n"
        f"{USER_MESSAGES_LABEL}\n{render_user_messages(user_messages)}\n\n"
        f"SUBTASK BEING EXECUTED: {current_subtask.strip() if current_subtask else '(none yet)'}\n\n"
        "CURRENT FRAME:"
    )
    parts = [text_part(head), image_part(frame), text_part("Answer in the REQUIRED OUTPUT FORMAT.")]
    return [system(template("transient")), {"role": "user", "content": parts}]


def flat_messages(
    task: TaskPrompt,
    plan: PlanList,
    user_messages: Sequence[str],
    recent: Sequence[np.ndarray],
    keyframes: Sequence[np.ndarray],
) -> list[dict[str, Any]]:
    """The MemER-like flat-memory baseline: keyframes it chose, then recent frames, JSON out."""
    head = f"{_context(task, plan, user_messages)}\n\nKEYFRAMES ({len(keyframes)}, oldest first):" + (
        "" if keyframes else " none yet"
    )
    parts = [
        text_part(head),
        *numbered_frames(keyframes, "Keyframe"),
        text_part(f"RECENT FRAMES ({len(recent)}, oldest first):"),
        *numbered_frames(recent, "Recent frame"),
        text_part("Answer with the JSON object only."),
    ]
    return [system(template("flat")), {"role": "user", "content": parts}]


def retry_message(error: str) -> dict[str, Any]:
    """The one re-ask after a ProtocolError: quote the parser's reason so the model can fix it."""
    return {
        "role": "user",
        "content": (
            f"{RETRY_HEADING}\nThe parser rejected it: {error.strip()}\n"
            "Answer the same request again, following the REQUIRED OUTPUT FORMAT exactly."
        ),
    }


__all__ = [
    "DEFAULT_SENTRY_CRITERIA",
    "DEFAULT_TAG_EXAMPLES",
    "TaskPrompt",
    "flat_messages",
    "planner_single_messages",
    "planner_turn1_messages",
    "planner_turn2_messages",
    "retry_message",
    "sentry_messages",
    "transient_messages",
]
