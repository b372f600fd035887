"""Stand-in VLM cost per request, over loopback HTTP, on frames rendered by the simulator.

The stand-in serves in the runtime's process (a thread) by default, sharing the GIL with the
control loop, so its per-request CPU time is what the loop can lose. This renders the first
~150 steps of an oracle Object Search episode, then times Sentry requests (8 frames) and
Planner turns (8 frames; turn 2 with the turn-1 frames again) through the project's client,
cold (first sight of the frames) and warm (perception cache hit). Perception dominates (tens
of ms a frame on this shared 2-core machine); a Sentry verdict reads only the frames it needs
(usually 1-3 of 8), a Planner turn 2 reads all of them. Goal: Sentry p50 <= 150 ms cold,
turn 2 p50 <= 500 ms.

    python benchmarks/standin.py [--requests 20]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")


def render_frames(steps: int) -> tuple[list[np.ndarray], str]:
    from hime.memory.working import composite
    from hime.sim.harness import SimEpisode

    with SimEpisode("object_search", 0, grasp_failure_rate=0.0) as ep:
        subtask = ep.oracle_next() or "inspect left box"
        frames = []
        while len(frames) < steps:
            obs = ep.robot.observe()
            for action in ep.policy.infer(obs, subtask)[:5]:
                ep.robot.act(action)
                frames.append(composite(ep.robot.observe()))
        return frames, ep.instruction


async def main(n: int) -> None:
    from hime.config import EndpointConfig
    from hime.schema import PlanList
    from hime.sim.vlm_server import start_standin
    from hime.vlm import prompts as P
    from hime.vlm.client import OpenAIClient

    frames, instruction = render_frames(8 * n + 8)
    task = P.TaskPrompt(instruction=instruction, sentry_criteria=P.DEFAULT_SENTRY_CRITERIA)
    with start_standin(seed=0, sentry_miss_rate=0.0) as server:
        async with OpenAIClient(EndpointConfig(url=server.url, max_retries=0), name="bench") as client:
            await client.chat(P.sentry_messages("reset", frames[:1], "x"))  # imports, first connection
            timings: dict[str, list[float]] = {"sentry cold": [], "sentry warm": [], "planner turn 1": [],
                                               "planner turn 2": []}
            plan = PlanList.from_texts(["inspect left box", "inspect middle box"])
            for i in range(n):
                window = frames[8 * i: 8 * i + 8]
                for key in ("sentry cold", "sentry warm"):
                    t0 = time.perf_counter()
                    await client.chat(P.sentry_messages("inspect left box", window, "x"))
                    timings[key].append(time.perf_counter() - t0)
                t1 = P.planner_turn1_messages(task, plan, [], window, step=8 * i, t=0.8 * i, memory_size=0)
                t0 = time.perf_counter()
                r1 = await client.chat(t1)
                timings["planner turn 1"].append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                await client.chat(P.planner_turn2_messages(t1, r1.text, [], {}))
                timings["planner turn 2"].append(time.perf_counter() - t0)
    print(f"stand-in over loopback HTTP, {n} requests each (includes client JPEG encoding):")
    for key, values in timings.items():
        ms = sorted(v * 1000 for v in values)
        print(f"  {key:15s} p50 {statistics.median(ms):7.1f} ms   max {ms[-1]:7.1f} ms")


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--requests", type=int, default=20)
    asyncio.run(main(parser.parse_args().requests))
