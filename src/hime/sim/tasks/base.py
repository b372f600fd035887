"""What a simulated task is: text for the agent, a layout, human events, and ground truth.

A `Task` is data plus small predicates on a `SimWorld`: the agent gets only `instruction`,
`sentry_criteria`, `tag_examples` and the events' texts; the rest (ground-truth subtasks and
their completion checks, the facts a memory must hold) is for scoring and for the oracle.

Progress is read off the world, never off a plan's claims: a ground-truth subtask counts as
done when its world condition holds now (an object where it belongs, a place the wrist camera
looked into). Order is not enforced: each condition is checked independently, and the conditions
are written so that doing later steps first cannot satisfy earlier ones by accident (a restore
only counts for a toy that was collected first, say).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from hime.schema import MemoryRecord
from hime.sim.scene import SceneLayout, kind_of

if TYPE_CHECKING:
    from hime.sim.world import SimWorld

Check = Callable[["SimWorld"], bool]


@dataclass
class GtSubtask:
    """One ground-truth subtask: its text in the plan grammar and its completion check."""

    text: str
    done: Check
    facts: list[set[str]] | None = None
    """Keyword sets a memory must hold before this subtask can be planned right (None: needs none)."""
    ready: Check = field(default=lambda w: True)
    """Whether it can be done yet (e.g. after a human event); the oracle skips it until then."""


@dataclass
class HumanEvent:
    """Something the human says (and maybe does) mid-episode, fired once when `due`."""

    text: str
    due: Callable[[SimWorld, int], bool]
    apply: Callable[[SimWorld], None] = field(default=lambda w: None)
    fired_at: int | None = None


@dataclass
class Task:
    name: str
    seed: int
    instruction: str
    sentry_criteria: str
    tag_examples: str
    layout: SceneLayout
    subtasks: list[GtSubtask]
    events: list[HumanEvent] = field(default_factory=list)
    secrets: dict[str, object] = field(default_factory=dict)
    """Seeded hidden choices (box contents, recipe, preference), for tests and traces only."""

    @property
    def total(self) -> int:
        return len(self.subtasks)

    def progress(self, world: SimWorld) -> tuple[int, int]:
        return sum(1 for s in self.subtasks if s.done(world)), self.total

    def fire_due(self, world: SimWorld, step: int) -> list[str]:
        """Apply every event now due (once each) and return what the human says."""
        said = []
        for ev in self.events:
            if ev.fired_at is None and ev.due(world, step):
                ev.apply(world)
                ev.fired_at = step
                said.append(ev.text)
        return said

    def event_fired(self, index: int) -> bool:
        return self.events[index].fired_at is not None


def count_kind(world: SimWorld, place: str, kind: str) -> int:
    return sum(1 for o in world.contents(place) if kind_of(o) == kind)


def colour(kind: str) -> str:
    """The colour word of a toy's name ("red block" -> "red")."""
    return kind.split()[0]


def article(word: str) -> str:
    return "an" if word[:1] in "aeiou" else "a"


def record_text(record: MemoryRecord) -> str:
    return (" ".join(record.tags) + " " + record.text).lower()


def fact_hit(facts: list[set[str]] | None, records: Iterable[MemoryRecord]) -> bool:
    """Whether memory holds every needed fact.

    Each keyword set must be matched by at least one record that is not marked past, matching
    meaning its lowercased tags + text contain every keyword of the set as a substring. No facts
    needed (None or empty) is a hit.
    """
    if not facts:
        return True
    texts = [record_text(r) for r in records if not r.is_past]
    return all(any(all(k.lower() in t for k in keys) for t in texts) for keys in facts)


SENTRY_CRITERIA = """Judgment Criteria:
- Inspect: done when the robot arm is above or extended into the place (box, bowl, recipe card), \
and the wrist view (LEFT half) shows its content and, for a box, its black background.
- Pick & Place: done when the object has been released at the destination: the gripper is open \
and above or moving up from the destination, and the object is no longer between the fingers.
- Reset: done when the robot arm is in the home pose: above the middle of the table, gripper \
open and pointing straight down at the table, not moving.
- The interior of every box is lined black to make its contents stand out in the wrist view."""
