"""Control-loop lateness and chunk-boundary stalls with a slow policy, with and without prefetch.

A 10 Hz loop with absolute deadlines (started once the first chunk is in hand) asks
`ChunkScheduler.next_action` every tick (chunks of 10, 5 executed) from a policy whose inference
takes 100, 300 or 600 ms (slept in the worker thread, +-10 % jitter: a remote policy server's
latency). Lateness is measured when the action is in hand (when it would be sent to the arm),
relative to the tick's deadline; a tick whose slot has passed is skipped and counted as missed.
A bare loop (no policy) runs in a separate process all along, and its ticks in each run's window
give the machine's own lateness (a shared 2-core box) is printed beside each run. Figures are the median
over `--repeats` runs (stalls and missed ticks: totals).

`--act` adds a real CPU policy: a small random ACT through LeRobotPolicy (needs `make lerobot`).

    .venv/bin/python benchmarks/executor.py [--ticks 100] [--repeats 3] [--latencies 0.1 0.3 0.6] [--act]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from hime.policies import ChunkScheduler, ChunkStats
from hime.protocols import Policy
from hime.schema import ACTION_DIM, Observation


class SleepPolicy:
    """Answers after `latency_s` (+-jitter) of wall time, releasing the GIL like a remote server."""

    def __init__(self, latency_s: float, jitter: float = 0.1, seed: int = 0, horizon: int = 10) -> None:
        self.latency_s = latency_s
        self.horizon = horizon
        self.jitter = jitter
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def infer(self, obs: Observation, task: str) -> np.ndarray:
        time.sleep(self.latency_s * self.rng.uniform(1 - self.jitter, 1 + self.jitter))
        return np.tile(np.asarray(obs.state, dtype=np.float64), (self.horizon, 1))


@dataclass
class LoopResult:
    ticks: int
    missed: int
    p50_ms: float
    p99_ms: float
    max_ms: float


def summarize(lateness: list[float], missed: int) -> LoopResult:
    ms = np.array(lateness) * 1000
    return LoopResult(len(ms), missed, float(np.percentile(ms, 50)), float(np.percentile(ms, 99)), float(ms.max()))


async def control_loop(step: Callable[[int], Awaitable[object]] | None, ticks: int, hz: float,
                       start_epoch: float) -> LoopResult:
    """Tick `ticks` times at `hz` from wall time `start_epoch` (shared with the bare-loop process)."""
    loop = asyncio.get_running_loop()
    period = 1.0 / hz
    t0 = loop.time() + (start_epoch - time.time())
    lateness: list[float] = []
    missed = slot = 0
    for executed in range(1, ticks + 1):
        deadline = t0 + slot * period
        delay = deadline - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        if step is not None:
            await step(executed)
        lateness.append(loop.time() - deadline)
        slot += 1
        due = math.floor((loop.time() - t0) / period)  # slots whose deadline has passed
        if due >= slot:
            missed += due - slot + 1
            slot = due + 1
    return summarize(lateness, missed)


class BareLoop:
    """A policy-free 10 Hz loop in another process for the whole benchmark: the machine's own lateness."""

    async def start(self, hz: float) -> None:
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, __file__, "--bare-child", str(hz), stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE)
        assert self.proc.stdout is not None
        await self.proc.stdout.readline()  # "ready"

    async def stop(self) -> list[tuple[float, float]]:
        out, _ = await self.proc.communicate(b"")
        return [tuple(x) for x in json.loads(out)]  # type: ignore[misc]


def window(ticks: list[tuple[float, float]], start: float, end: float) -> dict[str, float]:
    ms = np.array([late for t, late in ticks if start <= t <= end]) * 1000
    return {"ticks": len(ms), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(ms.max())}


async def measure(policy: Policy, *, prefetch: bool, ticks: int, hz: float, image: np.ndarray,
                  chunk_size: int = 10) -> dict[str, Any]:
    chunks: list[ChunkStats] = []
    sched = ChunkScheduler(policy, chunk_size=chunk_size, prefetch=prefetch, control_hz=hz, on_chunk=chunks.append)
    period = 1.0 / hz

    async def step(index: int) -> None:
        obs = Observation(images={"front": image, "wrist": image}, state=np.zeros(ACTION_DIM), step=index,
                          t=index * period)
        await sched.next_action(obs, "pick up red block from table and place it to left box")

    await step(0)  # the first chunk (a cold start) arrives before the deadline clock starts
    start = time.time() + period
    run = await control_loop(step, ticks, hz, start)
    end = time.time()
    await sched.aclose()
    latencies = [c.latency_s * 1000 for c in chunks]
    return {"prefetch": prefetch, "run": asdict(run), "window": (start, end), "stalls": sched.stalls,
            "stall_s": sched.stall_s, "chunks": len(chunks), "infer_ms_mean": float(np.mean(latencies)),
            "lead_ticks": sched.lead_ticks}


def combine(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Median figures over repeats; counts summed."""
    med = lambda part, key: float(np.median([r[part][key] for r in runs]))  # noqa: E731
    return {"prefetch": runs[0]["prefetch"], "repeats": len(runs),
            "run": {"ticks": sum(r["run"]["ticks"] for r in runs), "missed": sum(r["run"]["missed"] for r in runs),
                    "p50_ms": med("run", "p50_ms"), "p99_ms": med("run", "p99_ms"), "max_ms": med("run", "max_ms")},
            "bare": {"p99_ms": med("bare", "p99_ms"), "max_ms": med("bare", "max_ms")},
            "stalls": sum(r["stalls"] for r in runs), "chunks": sum(r["chunks"] for r in runs),
            "infer_ms_mean": float(np.mean([r["infer_ms_mean"] for r in runs])), "each": runs}


def row(name: str, r: dict[str, Any]) -> str:
    run, bare = r["run"], r["bare"]
    ratio = run["p99_ms"] / max(bare["p99_ms"], 0.1)
    return (f"{name:<14} {'yes' if r['prefetch'] else 'no':<8} {r['infer_ms_mean']:>8.0f} {r['chunks']:>6} "
            f"{r['stalls']:>6} {run['missed']:>6} {run['p50_ms']:>8.1f} {run['p99_ms']:>8.1f} {run['max_ms']:>8.1f} "
            f"{bare['p99_ms']:>9.1f} {ratio:>7.1f}x")


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ticks", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--hz", type=float, default=10.0)
    parser.add_argument("--latencies", type=float, nargs="+", default=[0.1, 0.3, 0.6])
    parser.add_argument("--act", action="store_true", help="also a random ACT through LeRobotPolicy (CPU)")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    blank = np.zeros((224, 224, 3), np.uint8)
    configs: list[tuple[str, Callable[[], Policy], np.ndarray, int]] = [
        (f"sleep {lat * 1000:.0f}ms", lambda lat=lat: SleepPolicy(lat), blank, 10) for lat in args.latencies]
    slowest = max(args.latencies)
    if slowest * args.hz > 5:  # beyond H/2 ticks: the remedy is a longer chunk
        horizon = 2 * math.ceil(slowest * args.hz) + 2
        configs.append((f"{slowest * 1000:.0f}ms H={horizon}", lambda: SleepPolicy(slowest, horizon=horizon),
                        blank, horizon))
    tmp = None
    if args.act:
        from hime.policies.lerobot import LeRobotPolicy, save_random_act

        tmp = tempfile.TemporaryDirectory()
        save_random_act(tmp.name)
        act = LeRobotPolicy.from_pretrained(tmp.name)
        noise = np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8)
        configs.append(("ACT (CPU)", lambda: act, noise, 10))
    print(f"{args.hz:g} Hz, {args.ticks} ticks x {args.repeats} repeats per row, chunks of 10 executing 5; "
          "lateness in ms (median over repeats)")
    header = (f"{'policy':<14} {'prefetch':<8} {'infer_ms':>8} {'chunks':>6} {'stalls':>6} {'missed':>6} "
              f"{'p50':>8} {'p99':>8} {'max':>8} {'bare_p99':>9} {'p99/bare':>8}")
    print(header)
    print("-" * len(header))
    bare = BareLoop()
    await bare.start(args.hz)
    grid: list[tuple[str, bool, list[dict[str, Any]]]] = []
    for name, make, image, horizon in configs:
        for prefetch in (False, True):
            runs = [await measure(make(), prefetch=prefetch, ticks=args.ticks, hz=args.hz, image=image,
                                  chunk_size=horizon) for _ in range(args.repeats)]
            grid.append((name, prefetch, runs))
    bare_ticks = await bare.stop()
    results = []
    for name, _, runs in grid:
        for r in runs:
            r["bare"] = window(bare_ticks, *r["window"])
        res = combine(runs) | {"policy": name}
        results.append(res)
        print(row(name, res), flush=True)
    print("stalls: ticks that waited for inference (the first chunk is fetched before the clock starts);"
          " missed: deadlines skipped because a tick ran past the next one")
    if tmp is not None:
        tmp.cleanup()
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


def bare_child(hz: float) -> None:
    """Tick until stdin closes; print [[wall time, lateness s], ...]."""
    import threading

    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()

    async def run() -> list[tuple[float, float]]:
        loop = asyncio.get_running_loop()
        period, t0, out = 1.0 / hz, loop.time(), []
        print("ready", flush=True)
        k = 0
        while not stop.is_set():
            k += 1
            await asyncio.sleep(max(0.0, t0 + k * period - loop.time()))
            out.append((time.time(), loop.time() - (t0 + k * period)))
        return out

    print(json.dumps(asyncio.run(run())))


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--bare-child":
        bare_child(float(sys.argv[2]))
    else:
        asyncio.run(main())
