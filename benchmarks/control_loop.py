"""Control-loop timing with the Sentry and Planner in flight, beside a bare asyncio loop.

Runs the real runtime on the wall clock at 10 Hz for `--seconds` against a loopback
OpenAI-compatible server (in its own process) that answers every request after `--delay` s, so
Sentry and Planner requests of 8 images each are always in flight. A bare asyncio loop at 10 Hz
runs in another process over the same window: this virtual machine pauses whole processes for
up to ~100 ms, so only the comparison means anything.

Prints tick lateness p50/p99 and missed ticks for both, their ratio, and the runtime's own
overhead per Planner invocation (both turns, excluding model time). Goals: p50 <= 2 ms, p99
within 1.5x of the bare loop's, no missed tick the bare loop did not miss; overhead p50 <= 30 ms.

    python benchmarks/control_loop.py [--seconds 60] [--delay 2.0]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import statistics
import sys
import tempfile
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from hime import Agent, AgentConfig, Observation, TaskPrompt, WallClock
from hime.memory.contextual import ContextualMemory
from hime.memory.embedders import MiniLMEmbedder
from hime.vlm.client import OpenAIClient
from hime.vlm.prompts import SENTRY_MARKER

TURN1 = ("<summary>q</summary><memory_operations><operation><type>QUERY</type><query>left_box</query>"
         "</operation></memory_operations><plan_list></plan_list>")
TURN2 = ("<summary>s</summary><memory_operations><operation><type>CREATE</type><tags>left_box, seen</tags>"
         "<text>the left box was seen</text><image_path>8</image_path></operation></memory_operations>"
         "<plan_list>[current] inspect left box\n[pending] reset</plan_list>")


def _serve(port_q: mp.Queue, delay: float) -> None:  # type: ignore[type-arg]
    class Handler(BaseHTTPRequestHandler):
        def log_message(self, *args: object) -> None:
            pass

        def _send(self, body: dict) -> None:  # type: ignore[type-arg]
            data = json.dumps(body).encode()
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)

        def do_GET(self) -> None:
            self._send({"object": "list", "data": [{"id": "bench", "object": "model"}]})

        def do_POST(self) -> None:
            req = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
            msgs = req["messages"]
            system = " ".join(m["content"] for m in msgs if m["role"] == "system")
            if SENTRY_MARKER in system:
                text = "<status>not_done</status>"
            else:
                text = TURN2 if any(m["role"] == "assistant" for m in msgs) else TURN1
            time.sleep(delay)
            self._send({"id": "x", "object": "chat.completion", "model": "bench",
                        "choices": [{"index": 0, "message": {"role": "assistant", "content": text},
                                     "finish_reason": "stop"}],
                        "usage": {"prompt_tokens": 3000, "completion_tokens": 80}})

    httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
    httpd.daemon_threads = True
    port_q.put(httpd.server_address[1])
    httpd.serve_forever()


def _bare_loop(seconds: float, hz: float, out_q: mp.Queue) -> None:  # type: ignore[type-arg]
    async def run() -> tuple[list[float], int]:
        period = 1.0 / hz
        t0 = time.monotonic()
        deadline = t0
        late: list[float] = []
        missed = 0
        while time.monotonic() - t0 < seconds:
            await asyncio.sleep(max(0.0, deadline - time.monotonic()))
            lateness = time.monotonic() - deadline
            if lateness >= period:
                k = int(lateness // period)
                missed += k
                deadline += k * period
            late.append(max(0.0, lateness))
            deadline += period
        return late, missed

    out_q.put(asyncio.run(run()))


class CameraArm:
    """A Robot whose frames are real simulator renders (shifted each tick), so encoding and
    keyframe writes cost what the main job's frames cost, without the simulator's own load."""

    camera_names = ("front", "wrist")

    def __init__(self) -> None:
        from hime.sim.harness import SimEpisode

        with SimEpisode("counting", 0) as ep:
            obs = ep.robot.observe()
        self._front, self._wrist = obs.images["front"], obs.images["wrist"]
        self.k = 0

    def connect(self) -> None: ...
    def safe(self) -> None: ...
    def disconnect(self) -> None: ...

    def observe(self) -> Observation:
        self.k += 1
        return Observation(images={"front": np.roll(self._front, self.k % 7, axis=1),
                                   "wrist": np.roll(self._wrist, self.k % 5, axis=0)}, state=np.zeros(7))

    def act(self, action: np.ndarray) -> None: ...


class Policy:
    def reset(self) -> None: ...

    def infer(self, obs: Observation, task: str) -> np.ndarray:
        return np.zeros((10, 7))


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values) * 1000.0, q)) if values else 0.0


async def run_agent(url: str, seconds: float, run_dir: Path, backend: str) -> Agent:
    base = AgentConfig.preset("hime", max_steps=int(seconds * 10), fallback_every=20)
    ep = base.planner.model_copy(update={"url": url, "model": "bench", "timeout_s": 30})
    es = base.sentry.model_copy(update={"url": url, "model": "bench", "timeout_s": 30})
    cfg = base.model_copy(update={"planner": ep, "sentry": es, "pending_policy": "continue"})
    # `server`: chroma in its own process, the wall clock's default in hime.run (its writes hold the GIL)
    memory = ContextualMemory.open(run_dir / "memory", backend=backend, embedder=MiniLMEmbedder(),
                                   images_dir=run_dir / "frames")
    agent = Agent(cfg, CameraArm(), Policy(), TaskPrompt(instruction="bench", sentry_criteria="bench"),
                  OpenAIClient(ep, name="planner"), OpenAIClient(es, name="sentry"), memory=memory,
                  clock=WallClock(), run_dir=run_dir)
    await agent.run()
    memory.close()
    return agent


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--delay", type=float, default=2.0)
    ap.add_argument("--memory-backend", default="server", choices=("server", "chroma", "numpy"))
    args = ap.parse_args()
    ctx = mp.get_context("spawn")
    port_q, bare_q = ctx.Queue(), ctx.Queue()
    server = ctx.Process(target=_serve, args=(port_q, args.delay), daemon=True)
    server.start()
    url = f"http://127.0.0.1:{port_q.get(timeout=30)}/v1"
    bare = ctx.Process(target=_bare_loop, args=(args.seconds, 10.0, bare_q), daemon=True)
    with tempfile.TemporaryDirectory() as tmp:
        result: dict[str, Agent] = {}
        t = threading.Thread(target=lambda: result.update(a=asyncio.run(run_agent(url, args.seconds, Path(tmp), args.memory_backend))))
        bare.start()
        t.start()
        t.join()
        bare_late, bare_missed = bare_q.get(timeout=args.seconds + 60)
        agent = result["a"]
    server.terminate()
    st = agent.executor.stats
    overhead = agent.planner.stats.overhead_s
    r50, r99 = pct(st.lateness_s, 50), pct(st.lateness_s, 99)
    b50, b99 = pct(bare_late, 50), pct(bare_late, 99)
    print(f"window {args.seconds:.0f} s at 10 Hz; server answers after {args.delay:.1f} s; "
          f"memory backend {args.memory_backend}; "
          f"sentry requests {agent.sentry.stats.requests if agent.sentry else 0}, "
          f"planner invocations {agent.planner.stats.invocations} ({agent.planner.stats.requests} requests)")
    print(f"{'':18s}{'p50 ms':>9s}{'p99 ms':>9s}{'missed':>8s}{'ticks':>7s}")
    print(f"{'hime runtime':18s}{r50:9.2f}{r99:9.2f}{st.missed:8d}{len(st.lateness_s):7d}")
    print(f"{'bare asyncio loop':18s}{b50:9.2f}{b99:9.2f}{bare_missed:8d}{len(bare_late):7d}")
    print(f"p99 ratio runtime/bare: {r99 / b99 if b99 else float('nan'):.2f} (goal <= 1.5); "
          f"missed beyond bare: {max(0, st.missed - bare_missed)} (goal 0); p50 goal <= 2 ms")
    if overhead:
        print(f"planner overhead per invocation (excl. model time): p50 {statistics.median(overhead) * 1000:.1f} ms, "
              f"max {max(overhead) * 1000:.1f} ms over {len(overhead)} invocations (goal p50 <= 30 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
