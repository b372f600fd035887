"""Wall time for a real robot, virtual time for the simulator.

The simulator must be reproducible: an episode with a seed must give the same steps whatever the
machine's load. `SimClock` is a discrete-event clock: virtual time advances only when every
registered actor (the Executor, Sentry and Planner coroutines) is waiting on the clock, either
sleeping until a time or waiting on a `Signal`. While any actor is busy (an HTTP request to a
model, a policy inference in a thread), time stands still; a model's latency is then *charged*
in virtual time from a latency model, so a slow Planner costs control steps exactly as it would on
a real robot, yet the result does not depend on how fast this machine answered.

`WallClock` has the same surface and simply uses the event loop's time.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from collections.abc import Iterator
from contextlib import contextmanager


class ClockDeadlock(RuntimeError):
    """Every actor waits on a signal and nothing is scheduled: the episode can never advance."""


class Signal:
    """An `asyncio.Event` that a `SimClock` can see: waiting on it counts as idle."""

    def __init__(self, clock: WallClock | SimClock) -> None:
        self._clock = clock
        self._flag = False
        self._waiters: list[asyncio.Future[None]] = []

    def is_set(self) -> bool:
        return self._flag

    def set(self) -> None:
        self._flag = True
        for fut in self._waiters:
            if not fut.done():
                fut.set_result(None)
                self._clock._woken()
        self._waiters.clear()

    def clear(self) -> None:
        self._flag = False

    async def wait(self) -> None:
        if self._flag:
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.append(fut)
        await self._clock._park(fut)


class WallClock:
    """Real time, from the event loop's monotonic clock, starting at 0 when created."""

    simulated = False

    def __init__(self) -> None:
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    async def sleep_until(self, t: float) -> None:
        delay = t - self.now()
        await asyncio.sleep(delay if delay > 0 else 0)

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))

    async def charge(self, seconds: float) -> None:
        """Account for a model's latency: on the wall clock it has already passed."""
        await asyncio.sleep(0)

    def signal(self) -> Signal:
        return Signal(self)

    @contextmanager
    def actor(self) -> Iterator[None]:
        yield

    # Signal hooks: on the wall clock waiting is just waiting.
    def _woken(self) -> None:
        pass

    async def _park(self, fut: asyncio.Future[None]) -> None:
        await fut


class SimClock:
    """Virtual time that advances only when all actors wait on it (see the module docstring)."""

    simulated = True

    def __init__(self, start: float = 0.0) -> None:
        self._now = start
        self._heap: list[tuple[float, int, asyncio.Future[None]]] = []
        self._seq = itertools.count()
        self._actors = 0
        self._waiting = 0
        self._advance_scheduled = False
        self._parked: set[asyncio.Future[None]] = set()

    def now(self) -> float:
        return self._now

    def signal(self) -> Signal:
        return Signal(self)

    @contextmanager
    def actor(self) -> Iterator[None]:
        """Register the running coroutine as one whose work holds virtual time still."""
        self._actors += 1
        try:
            yield
        finally:
            self._actors -= 1
            self._schedule_advance()

    async def sleep_until(self, t: float) -> None:
        if t <= self._now:
            await asyncio.sleep(0)
            return
        fut: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._heap, (t, next(self._seq), fut))
        await self._park(fut)

    async def sleep(self, seconds: float) -> None:
        await self.sleep_until(self._now + max(0.0, seconds))

    async def charge(self, seconds: float) -> None:
        """Let `seconds` of virtual time pass for the caller, as a model's reply would take."""
        await self.sleep(seconds)

    # --- internals -------------------------------------------------------------------------

    async def _park(self, fut: asyncio.Future[None]) -> None:
        self._waiting += 1
        self._parked.add(fut)
        self._schedule_advance()
        try:
            await fut
        except asyncio.CancelledError:
            if fut.cancelled():  # not resolved by us, so still counted as waiting
                self._waiting -= 1
                self._schedule_advance()
            raise
        finally:
            self._parked.discard(fut)

    def _woken(self) -> None:
        self._waiting -= 1

    def _schedule_advance(self) -> None:
        if not self._advance_scheduled:
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                return
            self._advance_scheduled = True
            loop.call_soon(self._advance)

    def _advance(self) -> None:
        self._advance_scheduled = False
        if self._actors == 0 or self._waiting < self._actors:
            return
        while self._heap and self._heap[0][2].done():
            heapq.heappop(self._heap)
        if not self._heap:
            err = ClockDeadlock(f"{self._actors} actors all wait on signals at t={self._now:.3f}s")
            for fut in list(self._parked):
                if not fut.done():
                    fut.set_exception(err)
                    self._waiting -= 1
            return
        t = self._heap[0][0]
        self._now = max(self._now, t)
        while self._heap and self._heap[0][0] <= self._now:
            _, _, fut = heapq.heappop(self._heap)
            if not fut.done():
                fut.set_result(None)
                self._waiting -= 1
