"""The virtual clock: time moves only when every actor waits, so episodes are reproducible."""

from __future__ import annotations

import asyncio
import time

import pytest

from hime.clock import ClockDeadlock, SimClock, WallClock


async def test_sleepers_interleave_in_virtual_time() -> None:
    clock = SimClock()
    log: list[tuple[str, float]] = []

    async def ticker(name: str, period: float, n: int) -> None:
        with clock.actor():
            t = 0.0
            for _ in range(n):
                t += period
                await clock.sleep_until(t)
                log.append((name, round(clock.now(), 6)))

    started = time.perf_counter()
    await asyncio.gather(ticker("fast", 0.1, 10), ticker("slow", 0.25, 4))
    assert time.perf_counter() - started < 0.5  # 1 s of virtual time, near-instant on the wall
    times = [t for _, t in log]
    assert times == sorted(times)
    assert ("slow", 1.0) in log and ("fast", 1.0) in log


async def test_time_stands_still_while_an_actor_is_busy() -> None:
    clock = SimClock()
    seen: list[float] = []

    async def busy() -> None:
        with clock.actor():
            await asyncio.to_thread(time.sleep, 0.05)  # real work: virtual time must not move
            seen.append(clock.now())
            await clock.charge(2.0)  # then its latency is charged in virtual time
            seen.append(clock.now())

    async def ticker() -> None:
        with clock.actor():
            for k in range(1, 31):
                await clock.sleep_until(k * 0.1)

    await asyncio.gather(busy(), ticker())
    assert seen[0] == 0.0
    assert seen[1] == pytest.approx(2.0)


async def test_signal_wakes_a_waiting_actor_without_advancing() -> None:
    clock = SimClock()
    sig = clock.signal()
    woke: list[float] = []

    async def waiter() -> None:
        with clock.actor():
            await sig.wait()
            woke.append(clock.now())

    async def setter() -> None:
        with clock.actor():
            await clock.sleep_until(0.7)
            sig.set()

    await asyncio.gather(waiter(), setter())
    assert woke == [pytest.approx(0.7)]


async def test_deadlock_is_reported_not_hung() -> None:
    clock = SimClock()
    a, b = clock.signal(), clock.signal()

    async def wait_on(sig) -> None:  # type: ignore[no-untyped-def]
        with clock.actor():
            await sig.wait()

    with pytest.raises(ExceptionGroup) as info:
        async with asyncio.timeout(2), asyncio.TaskGroup() as tg:
            tg.create_task(wait_on(a))
            tg.create_task(wait_on(b))
    assert info.group_contains(ClockDeadlock)


async def test_wall_clock_sleeps_for_real() -> None:
    clock = WallClock()
    t0 = clock.now()
    await clock.sleep_until(t0 + 0.05)
    assert clock.now() - t0 >= 0.045
