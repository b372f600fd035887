"""The live terminal view of an episode (rich): step, current subtask, plan, memory size.

Rendering is throttled to a few times a second and reads only cheap attributes, so the view
never costs the control loop more than a format call.
"""

from __future__ import annotations

import time
from types import TracebackType
from typing import TYPE_CHECKING

from rich.console import Group
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

if TYPE_CHECKING:
    from hime.agent import Agent

_STYLE = {"done": "green", "current": "bold yellow", "pending": "dim"}


class LiveView:
    def __init__(self, agent: Agent, min_interval_s: float = 0.25) -> None:
        self.agent = agent
        self.min_interval_s = min_interval_s
        self._last = 0.0
        self._live = Live(self._render(), refresh_per_second=4, transient=False)

    def __enter__(self) -> LiveView:
        self._live.__enter__()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._live.update(self._render())
        self._live.__exit__(exc_type, exc, tb)

    def update(self, agent: Agent) -> None:
        now = time.monotonic()
        if now - self._last >= self.min_interval_s:
            self._last = now
            self._live.update(self._render())

    def _render(self) -> Panel:
        a = self.agent
        head = Table.grid(padding=(0, 2))
        memory = getattr(a, "memory", None)
        head.add_row(f"step {a.step}/{a.config.max_steps}", f"t {a.clock.now():6.1f}s",
                     f"planner calls {a.planner.stats.requests}",
                     f"sentry calls {a.sentry.stats.requests if a.sentry else 0}",
                     f"memory {len(memory) if memory is not None and a.config.uses_contextual_memory else '-'}")
        plan = Text()
        for item in a.plan.items:
            plan.append(item.render() + "\n", style=_STYLE[item.status])
        if not a.plan.items:
            plan.append("(waiting for the Planner's first plan)", style="dim")
        current = a.procedural.current_text or "-"
        return Panel(Group(head, Text(f"current: {current}", style="bold"), plan),
                     title=f"HiMe · {a.task_name} · {a.config.method}", border_style="cyan")
