"""Control-loop lateness and chunk-boundary stalls with a slow policy, with and without prefetch.

A 10 Hz loop with absolute deadlines asks `ChunkScheduler.next_action` every tick (chunks of 10,
5 executed) from a policy whose inference takes 100, 300 or 600 ms (slept in the worker thread,
+-10 % jitter: a remote policy server's latency). Lateness is measured when the action is in hand
(when it would be sent to the arm), relative to the tick's deadline; a tick whose slot has passed
is skipped and counted as missed. Each run is preceded by a bare loop (no policy) in the same
window, so the machine's own lateness (a shared 2-core box) is printed beside it.

`--act` adds a real CPU policy: a small random ACT through LeRobotPolicy (needs `make lerobot`).

    .venv/bin/python benchmarks/executor.py [--ticks 60] [--latencies 0.1 0.3 0.6] [--act]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import tempfile
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass

import numpy as np

from hime.policies import ChunkScheduler, ChunkStats
from hime.protocols import Policy
from hime.schema import ACTION_DIM, Observation


class SleepPolicy:
    """Answers after `latency_s` (+-jitter) of wall time, releasing the GIL like a remote server."""

    def __init__(self, latency_s: float, jitter: float = 0.1, seed: int = 0) -> None:
        self.latency_s = latency_s
        self.jitter = jitter
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def infer(self, obs: Observation, task: str) -> np.ndarray:
        time.sleep(self.latency_s * self.rng.uniform(1 - self.jitter, 1 + self.jitter))
        return np.tile(np.asarray(obs.state, dtype=np.float64), (10, 1))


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


async def control_loop(step: Callable[[Observation], Awaitable[object]] | None, ticks: int, hz: float,
                       image: np.ndarray) -> LoopResult:
    loop = asyncio.get_running_loop()
    period = 1.0 / hz
    t0 = loop.time() + 0.05
    lateness: list[float] = []
    missed = slot = 0
    state = np.zeros(ACTION_DIM)
    for executed in range(ticks):
        deadline = t0 + slot * period
        delay = deadline - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        if step is not None:
            obs = Observation(images={"front": image, "wrist": image}, state=state, step=executed,
                              t=deadline - t0)
            await step(obs)
        lateness.append(loop.time() - deadline)
        slot += 1
        due = math.floor((loop.time() - t0) / period)  # slots whose deadline has passed
        if due >= slot:
            missed += due - slot + 1
            slot = due + 1
    return summarize(lateness, missed)


async def measure(policy: Policy, *, prefetch: bool, ticks: int, hz: float, image: np.ndarray) -> dict[str, object]:
    bare = await control_loop(None, ticks, hz, image)
    chunks: list[ChunkStats] = []
    sched = ChunkScheduler(policy, prefetch=prefetch, control_hz=hz, on_chunk=chunks.append)

    async def step(obs: Observation) -> None:
        await sched.next_action(obs, "pick up red block from table and place it to left box")

    run = await control_loop(step, ticks, hz, image)
    await sched.aclose()
    latencies = [c.latency_s * 1000 for c in chunks]
    return {"prefetch": prefetch, "run": asdict(run), "bare": asdict(bare), "stalls": sched.stalls,
            "stall_s": sched.stall_s, "chunks": len(chunks), "infer_ms_mean": float(np.mean(latencies)),
            "lead_ticks": sched.lead_ticks}


def row(name: str, r: dict[str, object]) -> str:
    run, bare = r["run"], r["bare"]
    assert isinstance(run, dict) and isinstance(bare, dict)
    ratio = run["p99_ms"] / max(bare["p99_ms"], 0.1)
    return (f"{name:<14} {'yes' if r['prefetch'] else 'no':<8} {r['infer_ms_mean']:>8.0f} {r['chunks']:>6} "
            f"{r['stalls']:>6} {run['missed']:>6} {run['p50_ms']:>8.1f} {run['p99_ms']:>8.1f} {run['max_ms']:>8.1f} "
            f"{bare['p99_ms']:>9.1f} {ratio:>7.1f}x")


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ticks", type=int, default=60)
    parser.add_argument("--hz", type=float, default=10.0)
    parser.add_argument("--latencies", type=float, nargs="+", default=[0.1, 0.3, 0.6])
    parser.add_argument("--act", action="store_true", help="also a random ACT through LeRobotPolicy (CPU)")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    image = np.zeros((224, 224, 3), np.uint8)
    results: list[dict[str, object]] = []
    print(f"{args.hz:g} Hz, {args.ticks} ticks per run, chunks of 10 executing 5; lateness in ms")
    header = (f"{'policy':<14} {'prefetch':<8} {'infer_ms':>8} {'chunks':>6} {'stalls':>6} {'missed':>6} "
              f"{'p50':>8} {'p99':>8} {'max':>8} {'bare_p99':>9} {'p99/bare':>8}")
    print(header)
    print("-" * len(header))
    for latency in args.latencies:
        for prefetch in (False, True):
            r = await measure(SleepPolicy(latency), prefetch=prefetch, ticks=args.ticks, hz=args.hz, image=image)
            r["policy"] = f"sleep {latency * 1000:.0f}ms"
            results.append(r)
            print(row(str(r["policy"]), r), flush=True)
    if args.act:
        from hime.policies.lerobot import LeRobotPolicy, save_random_act

        with tempfile.TemporaryDirectory() as d:
            save_random_act(d)
            policy = LeRobotPolicy.from_pretrained(d)
            rng = np.random.default_rng(0)
            image = rng.integers(0, 256, (224, 224, 3), dtype=np.uint8)
            for prefetch in (False, True):
                r = await measure(policy, prefetch=prefetch, ticks=args.ticks, hz=args.hz, image=image)
                r["policy"] = "ACT (CPU)"
                results.append(r)
                print(row("ACT (CPU)", r), flush=True)
    print("stalls: ticks that waited for inference (the first chunk after a reset is not counted);"
          " missed: deadlines skipped because a tick ran past the next one")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    asyncio.run(main())
