"""The three seeded task families (see the team brief and the paper's appendix)."""

from __future__ import annotations

from collections.abc import Callable

from hime.sim.tasks import counting, object_search, rearrangement
from hime.sim.tasks.base import GtSubtask, HumanEvent, Task, fact_hit

FAMILIES: dict[str, Callable[[int], Task]] = {
    "object_search": object_search.make,
    "counting": counting.make,
    "rearrangement": rearrangement.make,
}


def make_task(name: str, seed: int = 0) -> Task:
    """A task of one family, its hidden choices drawn from `seed`."""
    try:
        factory = FAMILIES[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; choose one of {sorted(FAMILIES)}") from None
    return factory(int(seed))


__all__ = ["FAMILIES", "GtSubtask", "HumanEvent", "Task", "fact_hit", "make_task"]
