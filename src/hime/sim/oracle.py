"""The ground-truth next subtask: the paper's human high-level baseline (simulator only).

It reads the task's ground truth and the world's state, so it knows hidden facts no Planner
may see; it exists to bound what a perfect Planner would score with the same low-level policy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from hime.sim.tasks.base import Task

if TYPE_CHECKING:
    from hime.sim.world import SimWorld


def oracle_next(task: Task, world: SimWorld) -> str | None:
    """The first ground-truth subtask not yet done in the world and doable now.

    None when every subtask is done; "reset" (park the arm) while the rest waits on the human.
    """
    pending = [s for s in task.subtasks if not s.done(world)]
    if not pending:
        return None
    for s in pending:
        if s.ready(world):
            return s.text
    return "reset"
