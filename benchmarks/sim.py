"""The simulator benchmark: HiMe's task progress per task over seeds, episode wall time, and costs.

Runs `python -m hime.run --task T --seed S` (the stand-in VLM over loopback HTTP, exactly the main
job) for every task and seed, `--jobs` at a time, then prints per task: mean task progress (goal
>= 0.9), mean and max wall time of one episode (goal <= 60 s here), steps, Planner requests per
subtask; and, measured in-process, render and physics cost per control step and the
simulated-time speed-up (virtual seconds per wall second) of a whole episode.

    python benchmarks/sim.py [--seeds 0-9] [--tasks counting,object_search,rearrangement] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

TASKS = ("counting", "object_search", "rearrangement")


def seeds_of(spec: str) -> list[int]:
    if "-" in spec:
        a, b = spec.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in spec.split(",")]


def run_one(task: str, seed: int, out: Path, method: str) -> dict:
    run_dir = out / f"{task}-{method}-{seed}"
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "hime.run", "--task", task, "--seed", str(seed), "--method", method,
                           "--out", str(run_dir), "--no-live"], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    summary = run_dir / "summary.json"
    if proc.returncode != 0 or not summary.exists():
        return {"task": task, "seed": seed, "failed": proc.stderr[-500:], "process_s": wall}
    data = json.loads(summary.read_text())
    trace = [json.loads(line) for line in (run_dir / "trace.jsonl").read_text().splitlines() if line.strip()]
    data["virtual_s"] = trace[-1]["t"] if trace else 0.0
    data["process_s"] = wall
    return data


def step_costs(task: str, n: int = 100) -> tuple[float, float]:
    """Render (observe: two cameras) and physics (act: one 0.1 s control period) cost per step, ms."""
    from hime.sim.harness import SimEpisode

    with SimEpisode(task, 0) as ep:
        obs = ep.robot.observe()
        t0 = time.perf_counter()
        for _ in range(n):
            obs = ep.robot.observe()
        t1 = time.perf_counter()
        for _ in range(n):
            ep.robot.act(obs.state)
        t2 = time.perf_counter()
    return (t1 - t0) / n * 1000, (t2 - t1) / n * 1000


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", default="0-9")
    ap.add_argument("--tasks", default=",".join(TASKS))
    ap.add_argument("--method", default="hime")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    tasks, seeds = args.tasks.split(","), seeds_of(args.seeds)
    with tempfile.TemporaryDirectory() as tmp:
        jobs = [(t, s) for t in tasks for s in seeds]
        t0 = time.perf_counter()
        with ThreadPoolExecutor(args.jobs) as pool:
            results = list(pool.map(lambda ts: run_one(ts[0], ts[1], Path(tmp), args.method), jobs))
        grid_s = time.perf_counter() - t0
    print(f"{len(jobs)} episodes ({args.method}), {args.jobs} at a time: {grid_s:.0f} s")
    print(f"{'task':15s}{'progress':>9s}{'min':>6s}{'wall s':>8s}{'max':>6s}{'steps':>7s}{'req/sub':>8s}"
          f"{'speed-up':>9s}{'failed':>7s}")
    for task in tasks:
        ok = [r for r in results if r["task"] == task and "failed" not in r]
        bad = [r for r in results if r["task"] == task and "failed" in r]
        if not ok:
            print(f"{task:15s} all {len(bad)} failed: {bad[0]['failed'] if bad else ''}")
            continue
        prog = [r["task_progress"] for r in ok]
        wall = [r["wall_s"] for r in ok]
        speed = [r["virtual_s"] / r["wall_s"] for r in ok if r["wall_s"]]
        print(f"{task:15s}{statistics.mean(prog):9.2f}{min(prog):6.2f}{statistics.mean(wall):8.1f}{max(wall):6.0f}"
              f"{statistics.mean(r['steps'] for r in ok):7.0f}"
              f"{statistics.mean(r['api_calls_per_subtask'] for r in ok):8.2f}{statistics.mean(speed):8.1f}x"
              f"{len(bad):7d}")
    for r in results:
        if "failed" in r:
            print(f"failed: {r['task']} seed {r['seed']}: {r['failed']}")
    render, physics = step_costs(tasks[0])
    print(f"per control step: render (2 cameras, 224x224) {render:.1f} ms, physics (0.1 s of sim) {physics:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
