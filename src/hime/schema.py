"""Pydantic models shared by every layer.

These are the nouns of HiMe: what the robot sees (Observation, Frame), what the Planner keeps
(PlanList, MemoryRecord), what the models answer (SentryVerdict, PlannerReply), and what an
episode reports (EpisodeSummary). Every layer speaks in these types so that a research script can
swap a robot, a policy or an endpoint without translating between ad-hoc dicts.
"""

from __future__ import annotations

import re
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PlainSerializer, PlainValidator

# --------------------------------------------------------------------------------------------
# numpy arrays inside pydantic models


def _as_array(value: Any) -> np.ndarray:
    return value if isinstance(value, np.ndarray) else np.asarray(value)


NDArray = Annotated[
    np.ndarray,
    PlainValidator(_as_array),
    PlainSerializer(lambda a: a.tolist(), when_used="json"),
]

ACTION_DIM = 7
"""6 joint positions (rad) + gripper opening in [0, 1] (1 = open)."""

JOINT_NAMES: tuple[str, ...] = (
    "waist",
    "shoulder",
    "elbow",
    "forearm_roll",
    "wrist_angle",
    "wrist_rotate",
)


class Observation(BaseModel):
    """One reading of the robot: named camera images (HxWx3 uint8) and the joint state.

    `state` is the same 7-vector as an action (6 joints in rad, gripper opening in [0, 1]) so a
    policy can be trained on (state, action) pairs without a conversion table.
    """

    model_config = ConfigDict(arbitrary_types_allowed=True, frozen=True)

    images: dict[str, NDArray]
    state: NDArray
    step: int = 0
    t: float = 0.0


class Frame(BaseModel):
    """A composite frame in working memory: wrist view left, third-person view right.

    The layout is the one the paper's prompts describe to the model, so it is fixed here rather
    than left to each caller.
    """

    model_config = ConfigDict(arbitrary_types_allowed=True, frozen=True)

    image: NDArray
    step: int
    t: float
    subtask_index: int = 0


# --------------------------------------------------------------------------------------------
# procedural memory: the plan

PlanStatus = Literal["done", "current", "pending"]


class PlanItem(BaseModel):
    status: PlanStatus
    text: str
    note: str | None = None

    def render(self) -> str:
        note = f" ({self.note})" if self.note else ""
        return f"[{self.status}] {self.text}{note}"


class PlanList(BaseModel):
    """The Planner's decomposition of the task; at most one item is `current`."""

    items: list[PlanItem] = Field(default_factory=list)

    @property
    def current_index(self) -> int | None:
        for i, item in enumerate(self.items):
            if item.status == "current":
                return i
        return None

    @property
    def current(self) -> PlanItem | None:
        i = self.current_index
        return None if i is None else self.items[i]

    @property
    def done_count(self) -> int:
        return sum(1 for item in self.items if item.status == "done")

    @property
    def is_complete(self) -> bool:
        """True only for a non-empty plan whose every line is done: an empty plan is not a finished one."""
        return bool(self.items) and all(item.status == "done" for item in self.items)

    def render(self) -> str:
        """The wire format the prompts use, one `[status] text (note)` line per item."""
        return "\n".join(item.render() for item in self.items)

    @classmethod
    def from_texts(cls, texts: list[str], done: int = 0) -> PlanList:
        """A plan whose first `done` items are done, the next current and the rest pending."""
        items = []
        for i, text in enumerate(texts):
            status: PlanStatus = "done" if i < done else ("current" if i == done else "pending")
            items.append(PlanItem(status=status, text=text))
        return cls(items=items)


# --------------------------------------------------------------------------------------------
# contextual memory

OpType = Literal["QUERY", "CREATE", "UPDATE", "DELETE"]


class RecordEvent(BaseModel):
    """One change in a record's life, kept so a researcher can audit what the Planner did."""

    op: Literal["CREATE", "UPDATE", "DELETE"]
    step: int = 0
    turn: int | None = None
    tags: list[str] | None = None
    text: str | None = None
    image: str | None = None


_PAST_RE = re.compile(r"\b(past|previously|formerly|no longer|used to|outdated|was)\b", re.I)


class MemoryRecord(BaseModel):
    """A fact the Planner chose to keep: tags for retrieval, a text, optionally a keyframe on disk.

    Ids are small integers, stable and never reused, because the model reads and writes them.
    """

    id: int
    tags: list[str] = Field(default_factory=list)
    text: str = ""
    image: str | None = None
    created_step: int = 0
    updated_step: int = 0
    history: list[RecordEvent] = Field(default_factory=list)

    @property
    def is_past(self) -> bool:
        """The paper labels changed facts as past by UPDATE rather than deleting them."""
        tags = {t.lower() for t in self.tags}
        return bool(tags & {"past", "outdated", "previous", "old"}) or bool(
            re.match(r"^\s*\(?(past|outdated|previously)\b", self.text, re.I)
        )


class MemoryOperation(BaseModel):
    """One `<operation>` of the Planner's reply; `image_index` is 1-based into the request's images."""

    type: OpType
    query: str | None = None
    id: int | None = None
    tags: list[str] = Field(default_factory=list)
    text: str | None = None
    image_index: int | None = None
    reason: str | None = None


# --------------------------------------------------------------------------------------------
# model replies


class ChatResult(BaseModel):
    """One completed chat request, with what a server reports about it (tokens, time)."""

    text: str
    model: str = ""
    prompt_tokens: int = 0
    completion_tokens: int = 0
    latency_s: float = 0.0
    attempts: int = 1
    images: int = 0
    wall_s: float = 0.0
    """Including retries, backoff sleeps and image encoding (`latency_s` is the successful attempt only)."""
    finish_reason: str = ""
    """As the server reports it; "length" explains a truncated reply."""


class SentryVerdict(BaseModel):
    done: bool
    raw: str = ""


class PlannerReply(BaseModel):
    summary: str = ""
    operations: list[MemoryOperation] = Field(default_factory=list)
    plan: PlanList | None = None
    raw: str = ""
    keyframes: list[int] = Field(default_factory=list)
    """Flat-memory baseline only: 1-based indices of recent frames the model nominates as keyframes."""
    rejected: list[str] = Field(default_factory=list)
    """What the parser skipped or corrected (an operation without a type, a second [current]), with why."""


# --------------------------------------------------------------------------------------------
# episode report

Terminated = Literal["plan_complete", "max_steps", "fault", "interrupted"]


class EpisodeSummary(BaseModel):
    """The `summary.json` contract (DESIGN.md section 4); the evaluation harness reads only this."""

    task: str
    method: str
    seed: int
    steps: int
    subtasks_total: int
    subtasks_done: int
    task_progress: float
    planner_requests: int
    planner_invocations: int
    api_calls_per_subtask: float
    sentry_requests: int
    memory_hit_rate: float | None
    memory_size: int
    wall_s: float
    control_lateness_p50_ms: float
    control_lateness_p99_ms: float
    control_missed_ticks: int
    terminated: Terminated
    faults: dict[str, int] = Field(default_factory=dict)
