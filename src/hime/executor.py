"""The Executor (transient memory): one control tick on an absolute deadline.

Deadlines are absolute (`t0 + k * period`), so a late tick does not push every later one back;
a tick that starts more than a period late counts the ticks it skipped as missed, and the next
deadline is re-anchored instead of bursting to catch up (a robot must not replay stale commands).
Every blocking call (the robot's serial I/O and cameras, policy inference) leaves the event loop.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field

import numpy as np

from hime.clock import WallClock
from hime.memory.working import WorkingMemory, composite
from hime.policies.chunking import ChunkScheduler
from hime.protocols import Clock, Robot
from hime.schema import Frame, Observation
from hime.trace import LatencyStats, Trace


@dataclass
class Executor:
    robot: Robot
    scheduler: ChunkScheduler
    clock: Clock | WallClock
    trace: Trace
    working: WorkingMemory
    period: float
    step: int = 0
    stats: LatencyStats = field(default_factory=LatencyStats)
    _deadline: float | None = None
    last_obs: Observation | None = None
    last_action: np.ndarray | None = None

    def rearm(self) -> None:
        """Restart the deadline grid from now (after holding still while a plan was pending)."""
        self._deadline = None

    async def wait_deadline(self) -> None:
        now = self.clock.now()
        if self._deadline is None:
            self._deadline = now
        await self.clock.sleep_until(self._deadline)
        lateness = self.clock.now() - self._deadline
        missed = 0
        if lateness >= self.period:
            missed = math.floor(lateness / self.period)
            self._deadline += missed * self.period
        self.stats.add(lateness if not self.clock.simulated else 0.0, missed)
        self._deadline += self.period

    async def _observe(self, subtask_index: int) -> Observation:
        """Read the robot (in a thread) and keep the composite frame in working memory."""
        obs = await asyncio.to_thread(self.robot.observe)
        obs = obs.model_copy(update={"step": self.step, "t": self.clock.now()})
        image = composite(obs)  # a 224x448 hstack: ~50 us, cheaper than a thread hop
        self.working.add(Frame(image=image, step=self.step, t=obs.t, subtask_index=subtask_index))
        return obs

    async def prime(self, subtask_index: int) -> None:
        """One observation before the first plan, so the first Planner turn sees the scene."""
        await self._observe(subtask_index)

    async def tick(self, task: str | None, subtask_index: int) -> Observation:
        """Observe, remember the frame, and (when there is a subtask) act on the next action."""
        obs = self.last_obs = await self._observe(subtask_index)
        self.last_action = None
        if task is not None:
            action = await self.scheduler.next_action(obs, task)
            await asyncio.to_thread(self.robot.act, action)
            self.last_action = action
        self.step += 1
        return obs
