"""ChunkScheduler on the virtual and the wall clock, with a slow CountingPolicy."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from hime.clock import SimClock
from hime.errors import PolicyError
from hime.policies import ChunkScheduler, ChunkStats, validate_chunk
from policy_helpers import CountingPolicy, obs_at


async def run_sim(sched: ChunkScheduler, clock: SimClock, n: int, task: str = "pick", start: int = 0,
                  period: float = 0.1, waited: list[float] | None = None) -> np.ndarray:
    """A fixed-rate loop on the virtual clock; `waited` collects virtual time spent in next_action."""
    out = []
    with clock.actor():
        for k in range(start, start + n):
            await clock.sleep_until(k * period)
            t0 = clock.now()
            out.append(await sched.next_action(obs_at(k, period), task))
            if waited is not None:
                waited.append(clock.now() - t0)
    return np.array(out)


async def run_wall(sched: ChunkScheduler, n: int, hz: float, task: str = "pick") -> np.ndarray:
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    out = []
    for k in range(n):
        delay = t0 + k / hz - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        out.append(await sched.next_action(obs_at(k, 1 / hz), task))
    return np.array(out)


def assert_aligned(actions: np.ndarray, start: int = 0) -> None:
    """Column 0 of the action executed at tick k must be k: the chunk was aligned to its tick."""
    np.testing.assert_allclose(actions[:, 0], np.arange(start, start + len(actions)), atol=1e-9)


@pytest.mark.parametrize("latency_steps", [0, 2, 4])
async def test_simulated_prefetch_is_aligned_stall_free_and_deterministic(latency_steps: int) -> None:
    runs = []
    for _ in range(2):
        policy = CountingPolicy()
        stats: list[ChunkStats] = []
        sched = ChunkScheduler(policy, simulated=True, sim_latency_steps=latency_steps, on_chunk=stats.append)
        actions = await run_sim(sched, SimClock(), 40)
        await sched.aclose()
        assert_aligned(actions)
        assert sched.stalls == 0 and sched.cold_starts == 1
        # a new chunk every execute_steps ticks, asked for latency_steps ticks before it is due
        expected = [0] + [5 * i - latency_steps for i in range(1, 8)]
        assert [s for s, _ in policy.calls][:8] == expected
        assert all(s.dropped == (0 if s.cold else latency_steps) for s in stats)
        runs.append((actions, policy.calls))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]


async def test_simulated_latency_longer_than_half_chunk_stalls_and_charges_the_clock() -> None:
    # 6 steps of latency, 10-step chunks: each chunk leaves 4 usable actions, 6 are needed
    clock = SimClock()
    sched = ChunkScheduler(CountingPolicy(), simulated=True, sim_latency_steps=6, clock=clock)
    waited: list[float] = []
    actions = await run_sim(sched, clock, 30, waited=waited)
    assert_aligned(actions)
    assert sched.stalls > 0
    assert sched.stall_s == pytest.approx(sched.stalls * 0.2)  # 2 ticks short per chunk
    assert sum(waited) == pytest.approx(sched.stall_s + 0.6)  # the waits (and the cold start) cost virtual time


async def test_simulated_without_prefetch_waits_at_every_boundary() -> None:
    clock = SimClock()
    policy = CountingPolicy()
    sched = ChunkScheduler(policy, simulated=True, prefetch=False, sim_latency_steps=3, clock=clock)
    waited: list[float] = []
    actions = await run_sim(sched, clock, 30, waited=waited)
    assert_aligned(actions)
    assert [s for s, _ in policy.calls] == [0, 5, 10, 15, 20, 25]
    assert sched.stalls == 5 and sched.cold_starts == 1
    assert sched.stall_s == pytest.approx(5 * 0.3)
    assert sum(waited) == pytest.approx(6 * 0.3)


async def test_wall_clock_prefetch_hides_latency_and_no_prefetch_does_not() -> None:
    # 40 ms ticks: a 5-step window is 200 ms against 30 ms of inference, a margin that holds on a
    # loaded 2-core machine (the budget at 10 Hz is benchmarks/executor.py's to measure)
    hz = 25.0
    results = {}
    for prefetch in (True, False):
        policy = CountingPolicy(latency_s=0.03)
        sched = ChunkScheduler(policy, prefetch=prefetch, control_hz=hz)
        actions = await run_wall(sched, 40, hz)
        await sched.aclose()
        assert_aligned(actions)
        assert not policy.overlapped  # one inference at a time
        results[prefetch] = (sched.stalls, sched.chunks)
    assert results[True][0] == 0
    assert results[False][0] == results[False][1] - 1 > 0  # every chunk but the first was waited for


@pytest.mark.parametrize("blend", ["latest", "weighted_average"])
async def test_overlapping_chunks_replace_or_blend(blend: str) -> None:
    stats: list[ChunkStats] = []
    sched = ChunkScheduler(CountingPolicy(), simulated=True, sim_latency_steps=2, blend=blend,  # type: ignore[arg-type]
                           on_chunk=stats.append)
    actions = await run_sim(sched, SimClock(), 16)
    assert_aligned(actions)  # column 0 agrees between chunks, so blending keeps it
    source = actions[:, 1]  # observation step the action came from (blended: a mix)
    if blend == "latest":
        assert source[5] == 3 and source[10] == 8 and source[13] == 8
        assert [s.blended for s in stats][:3] == [0, 0, 0]
    else:
        # chunk from obs 3 meets ticks 5-9 of chunk 0: 0.3 * 0 + 0.7 * 3
        assert source[5] == pytest.approx(2.1) and source[9] == pytest.approx(2.1)
        # chunk from obs 8 meets ticks 10-12 of the obs-3 chunk: 0.3 * 3 + 0.7 * 8
        assert source[10] == pytest.approx(6.5) and source[13] == 8
        assert [s.blended for s in stats][:3] == [0, 5, 3]
    assert [(s.tick_requested, s.tick_arrived, s.queue_len) for s in stats][:3] == [(0, 0, 0), (3, 5, 5), (8, 10, 3)]


async def test_reset_discards_the_in_flight_chunk_of_the_old_task() -> None:
    policy = CountingPolicy(latency_s=0.15)
    stats: list[ChunkStats] = []
    sched = ChunkScheduler(policy, control_hz=50, on_chunk=stats.append)
    a = await sched.next_action(obs_at(0), "inspect left box")  # cold; then a prefetch starts at once
    assert sched._inflight is not None
    sched.reset()
    b = await sched.next_action(obs_at(1), "reset")
    await asyncio.sleep(0.2)
    c = await sched.next_action(obs_at(2), "reset")
    await sched.aclose()
    ids = policy.task_ids
    assert a[2] == ids["inspect left box"] and b[2] == c[2] == ids["reset"]
    assert [s.task for s in stats if s.task != "reset"] == ["inspect left box"]  # the prefetch was dropped
    assert policy.resets == 1 and not policy.overlapped
    assert b[0] == 1 and c[0] == 2  # the new chunk counts ticks from the reset: obs 1 is its tick 0


async def test_task_change_without_reset_resets_anyway() -> None:
    policy = CountingPolicy()
    sched = ChunkScheduler(policy, simulated=True)
    await run_sim(sched, SimClock(), 3, task="inspect left box")
    action = await sched.next_action(obs_at(3), "inspect right box")
    assert action[2] == policy.task_ids["inspect right box"] and policy.resets == 1
    await sched.aclose()


async def test_failed_prefetch_runs_on_the_buffer_then_recovers() -> None:
    policy = CountingPolicy(fail_on_calls={1})
    sched = ChunkScheduler(policy, simulated=True)
    actions = await run_sim(sched, SimClock(), 20)
    assert_aligned(actions)
    assert sched.errors == 1 and sched.stalls == 0
    assert [s for s, _ in policy.calls][:3] == [0, 5, 6]  # failed at the boundary, retried next tick


@pytest.mark.parametrize("simulated", [False, True])
async def test_failure_with_an_empty_queue_raises_policy_error(simulated: bool) -> None:
    sched = ChunkScheduler(CountingPolicy(fail_on_calls={0}), simulated=simulated)
    with pytest.raises(PolicyError, match="injected failure"):
        await sched.next_action(obs_at(0), "pick")
    # the loop survives: the next tick asks again
    action = await sched.next_action(obs_at(1), "pick")
    assert action[1] == 1
    await sched.aclose()
    with pytest.raises(PolicyError, match="closed"):
        await sched.next_action(obs_at(2), "pick")


@pytest.mark.parametrize("bad", [np.zeros((10, 6)), np.zeros(7), np.full((10, 7), np.nan), [["a"] * 7]])
def test_validate_chunk_rejects_bad_chunks(bad: object) -> None:
    with pytest.raises(PolicyError):
        validate_chunk(bad)


async def test_long_policy_chunk_is_truncated_and_short_one_used() -> None:
    for horizon, expected_calls in ((50, [0, 5, 10, 15]), (3, [0, 3, 6, 9, 12, 15, 18])):
        policy = CountingPolicy(horizon=horizon)
        sched = ChunkScheduler(policy, simulated=True)
        actions = await run_sim(sched, SimClock(), 20)
        assert_aligned(actions)
        assert [s for s, _ in policy.calls][: len(expected_calls)] == expected_calls


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        ChunkScheduler(CountingPolicy(), chunk_size=5, execute_steps=6)
    with pytest.raises(ValueError):
        ChunkScheduler(CountingPolicy(), blend="mean")  # type: ignore[arg-type]
