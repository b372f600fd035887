"""Memory management policies: the paper's ablations of what the Planner may do to its memory.

- `active`: QUERY / CREATE / UPDATE / DELETE (HiMe).
- `append_only`: QUERY / CREATE only (the paper's "no management").
- `fifo`: QUERY / CREATE with a budget; over budget the oldest record (lowest id) is evicted.
- `limited_active`: all four ops with a budget; over budget the memory evicts, in order,
  (1) records marked past (`MemoryRecord.is_past`), (2) the least recently written (lowest
  `updated_step`), (3) the oldest (lowest id); records written by the batch being applied are
  evicted only when the batch alone exceeds the budget. Past facts go first because the model
  keeps them only for contrast; among current facts the ones it has not touched longest are the
  ones it relies on least.

Modality filters (`present`) change what a prompt shows, not what is stored, so the same store
serves the `only_text` and `only_image` ablations.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Literal

from hime.schema import MemoryRecord, OpType

PolicyName = Literal["active", "append_only", "fifo", "limited_active"]
Modality = Literal["mixed", "text_only", "image_only"]

ALLOWED_OPS: dict[str, frozenset[OpType]] = {
    "active": frozenset({"QUERY", "CREATE", "UPDATE", "DELETE"}),
    "append_only": frozenset({"QUERY", "CREATE"}),
    "fifo": frozenset({"QUERY", "CREATE"}),
    "limited_active": frozenset({"QUERY", "CREATE", "UPDATE", "DELETE"}),
}
BUDGETED = frozenset({"fifo", "limited_active"})


def check_policy(policy: str, budget: int | None) -> None:
    if policy not in ALLOWED_OPS:
        raise ValueError(f"unknown memory policy {policy!r}; known: {', '.join(ALLOWED_OPS)}")
    if policy in BUDGETED and (budget is None or budget < 1):
        raise ValueError(f"memory policy {policy!r} needs a budget >= 1")


def evictions(policy: str, budget: int | None, live: Mapping[int, MemoryRecord],
              touched: Iterable[int] = ()) -> list[int]:
    """Ids to evict so that at most `budget` records stay live after a batch."""
    if policy not in BUDGETED or budget is None or len(live) <= budget:
        return []
    excess = len(live) - budget
    if policy == "fifo":
        return sorted(live)[:excess]
    fresh = set(touched)

    def rank(rid: int) -> tuple[bool, bool, int, int]:
        r = live[rid]
        return (rid in fresh, not r.is_past, r.updated_step, rid)

    return sorted(live, key=rank)[:excess]


def present(record: MemoryRecord, modality: Modality) -> MemoryRecord:
    """What a prompt shows of a record: text only drops the image, image only drops the text."""
    if modality == "mixed":
        return record
    if modality == "text_only":
        return record.model_copy(update={"image": None})
    if modality == "image_only":
        return record.model_copy(update={"text": ""})
    raise ValueError(f"unknown modality {modality!r}; known: mixed, text_only, image_only")
