"""Procedural memory: the plan, how it changed, and what the user said.

The plan is the only state the Executor reads (its current line is the policy's task string);
the Planner writes it. User messages queue here until the next Planner turn consumes them, and all
of them stay in the log, since a later turn may need what was said at the start.
"""

from __future__ import annotations

from pydantic import BaseModel, Field

from hime.schema import PlanItem, PlanList


class PlanChange(BaseModel):
    step: int
    source: str
    plan: PlanList


class ProceduralMemory(BaseModel):
    instruction: str
    plan: PlanList = Field(default_factory=PlanList)
    history: list[PlanChange] = Field(default_factory=list)
    user_messages: list[str] = Field(default_factory=list)
    unread: int = 0
    subtask_index: int = 0
    """Counts changes of the current subtask; working memory segments frames by it."""

    @property
    def current_text(self) -> str | None:
        item = self.plan.current
        return None if item is None else item.text

    def tell(self, text: str) -> None:
        self.user_messages.append(text)
        self.unread += 1

    def take_unread(self) -> list[str]:
        """Messages the Planner has not yet seen (they are kept in `user_messages` too)."""
        new = self.user_messages[len(self.user_messages) - self.unread:] if self.unread else []
        self.unread = 0
        return new

    def set_plan(self, plan: PlanList, *, step: int, source: str) -> bool:
        """Replace the plan; True when the current subtask changed (the Executor must switch)."""
        before = (self.current_text, self.plan.done_count)
        self.plan = plan
        self.history.append(PlanChange(step=step, source=source, plan=plan))
        # a new current line, or the same text once more after a line was ticked off (counting
        # plans the same pick several times in a row): either way a fresh subtask for the Executor
        text, done = self.current_text, self.plan.done_count
        changed = text != before[0] or (text is not None and done > before[1])
        if changed:
            self.subtask_index += 1
        return changed

    def advance_to(self, subtask: str | None, complete: bool, *, step: int, source: str) -> bool:
        """For single-subtask planners (transient, flat, oracle): keep a running plan of what was done.

        The previous current line becomes done when the planner moves on; `complete` closes it.
        """
        items = [PlanItem(status="done", text=i.text, note=i.note) if i.status == "current" else i
                 for i in self.plan.items]
        current = self.plan.current
        if complete:
            plan = PlanList(items=items or ([PlanItem(status="done", text=subtask)] if subtask else []))
        elif current is not None and subtask is not None and subtask.strip().lower() == current.text.strip().lower():
            return False
        else:
            if subtask is None:
                return False
            plan = PlanList(items=[*items, PlanItem(status="current", text=subtask)])
        return self.set_plan(plan, step=step, source=source)
