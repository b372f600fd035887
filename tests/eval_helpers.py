"""Hand-made run directories for the evaluation harness tests.

They follow the runtime's trace format (src/hime/agent.py, planner.py, sentry.py): per invocation
a `planner_invocation`, one `planner_request` per HTTP request, one `planner_turn` per logical
turn; `memory_op` + `memory_changed`; `sentry_verdict` with the simulator's `truth`;
`gt_progress`; `memory_check`. The numbers are chosen by the test so the expected metrics are
known by hand.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from hime.eval.runner import TrialSpec, hime_run_command
from hime.schema import EpisodeSummary


def write_run_dir(
    run_dir: Path, *, task: str = "counting", method: str = "hime", seed: int = 0,
    done: int = 3, total: int = 6, invocations: list[list[tuple[float, int]]] | None = None,
    checks: list[bool] | None = None, verdicts: list[tuple[bool, bool | None]] | None = None,
    memory: list[tuple[str, int]] | None = None, model: str = "hime-standin", frames: int = 2,
    truncate_last: bool = False, summary: bool = True,
) -> Path:
    """A run directory; `invocations` holds per Planner call the (latency_s, completion_tokens)
    of each HTTP request; `memory` holds (op, id) pairs; `verdicts` holds (done, truth)."""
    invocations = invocations if invocations is not None else [[(1.0, 100), (2.0, 200)]]
    checks = checks or []
    verdicts = verdicts or []
    memory = memory or []
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "frames").mkdir(exist_ok=True)
    for i in range(frames):
        img = np.full((32, 64, 3), 40 * i, dtype=np.uint8)
        Image.fromarray(img).save(run_dir / "frames" / f"key{i}.png")
    events: list[dict[str, Any]] = []
    step = 0

    def ev(name: str, **fields: Any) -> None:
        events.append({"event": name, "step": step, "t": step / 10, **fields})

    ev("episode_start", task=task, method=method, seed=seed)
    ev("user_message", text="Read the recipe card & put 2 servings into the bowl.")
    for n, requests in enumerate(invocations, start=1):
        step += 10
        ev("planner_invocation", reason="start" if n == 1 else "sentry", turn=n)
        for turn, (latency, completion) in enumerate(requests, start=1):
            ev("planner_request", turn=str(turn), latency_s=latency, prompt_tokens=1000,
               completion_tokens=completion, images=2, attempts=1, model=model)
        ev("planner_turn", turn=len(requests), plan="[current] inspect recipe card\n[pending] reset",
           summary="looked at the card")
        ev("subtask", index=n - 1, text=f"pick up tomato from tomato plate and place it to bowl #{n}")
    size = 0
    for op, rec_id in memory:
        step += 1
        size += {"CREATE": 1, "DELETE": -1}.get(op, 0)
        ev("memory_op", op=op, id=rec_id, tags=["recipe card"], text=f"record {rec_id} <b>",
           image="frames/key0.png" if op == "CREATE" else None, image_index=1)
        ev("memory_changed", ids=[rec_id], size=size)
    for d, truth in verdicts:
        step += 10
        ev("sentry_request", subtask="inspect recipe card", frames=[step - 1, step])
        ev("sentry_verdict", subtask="inspect recipe card", done=d, truth=truth, latency_s=0.1)
    for hit in checks:
        step += 1
        ev("memory_check", needed=[["recipe card", "tomato"]], hit=hit)
    step += 1
    ev("fault", kind="planner_protocol", message="turn 1: no <plan_list>")
    ev("gt_progress", done=done, total=total)
    requests = sum(len(r) for r in invocations)
    s = EpisodeSummary(
        task=task, method=method, seed=seed, steps=step, subtasks_total=total, subtasks_done=done,
        task_progress=done / total, planner_requests=requests, planner_invocations=len(invocations),
        api_calls_per_subtask=requests / total, sentry_requests=len(verdicts),
        memory_hit_rate=(sum(checks) / len(checks)) if checks else None, memory_size=size, wall_s=1.5,
        control_lateness_p50_ms=0.1, control_lateness_p99_ms=0.9, control_missed_ticks=0,
        terminated="max_steps", faults={"planner_protocol": 1},
    )
    ev("episode_end", **s.model_dump(mode="json"))
    lines = [json.dumps(e) for e in events]
    text = "\n".join(lines) + "\n"
    if truncate_last:
        text += '{"event": "tick_stats", "step": 99'
    (run_dir / "trace.jsonl").write_text(text)
    if summary:
        (run_dir / "summary.json").write_text(s.model_dump_json(indent=1))
    return run_dir


def write_trial(grid: Path, spec: TrialSpec, **kwargs: Any) -> Path:
    """A finished trial of a grid, as the runner would leave it."""
    d = spec.directory(grid)
    write_run_dir(d, task=spec.task, method=spec.method, seed=spec.seed, **kwargs)
    (d / "spec.json").write_text(spec.model_dump_json())
    return d


FAKE_TRIAL = r"""
import argparse, json, os, sys, time
from pathlib import Path
p = argparse.ArgumentParser()
p.add_argument("--task", required=True)
p.add_argument("--method", required=True)
p.add_argument("--seed", type=int, required=True)
p.add_argument("--out", type=Path, required=True)
p.add_argument("--set", action="append", default=[])
p.add_argument("--max-steps", type=int)
args = p.parse_args(sys.argv[2:])
with open(sys.argv[1], "a") as f:
    f.write(json.dumps({"task": args.task, "method": args.method, "seed": args.seed, "set": args.set,
                        "max_steps": args.max_steps, "pid": os.getpid()}) + "\n")
if args.method == "crash":
    print("Traceback: boom in the fake runtime", file=sys.stderr)
    sys.exit(1)
if args.method == "hang":
    time.sleep(60)
out = args.out
out.mkdir(parents=True, exist_ok=True)
done = args.seed % 3 + 1
summary = dict(task=args.task, method=args.method, seed=args.seed, steps=100, subtasks_total=3,
    subtasks_done=done, task_progress=done / 3, planner_requests=2 * done, planner_invocations=done,
    api_calls_per_subtask=2 * done / 3, sentry_requests=5, memory_hit_rate=None, memory_size=args.seed,
    wall_s=0.01, control_lateness_p50_ms=0.0, control_lateness_p99_ms=0.0, control_missed_ticks=0,
    terminated="plan_complete", faults={})
window = [s.split("=")[1] for s in args.set if s.startswith("sentry_window=")]
verdicts = [{"event": "sentry_verdict", "step": 10, "t": 1.0, "done": True, "truth": window != ["1"]}]
events = [{"event": "gt_progress", "step": 1, "t": 0.1, "done": done, "total": 3}, *verdicts]
(out / "trace.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
(out / "summary.json").write_text(json.dumps(summary))
"""


def fake_command_factory(log: Path):
    """The runtime's real command line, answered by a tiny script instead of the simulator (a fake
    response: the runner's subprocess machinery and the CLI arguments are the real ones)."""

    def factory(spec: TrialSpec, trial_dir: Path) -> list[str]:
        command = hime_run_command(spec, trial_dir)
        assert command[1:3] == ["-m", "hime.run"]
        return [command[0], "-c", FAKE_TRIAL, str(log), *command[3:]]

    return factory


def ran(log: Path) -> list[dict[str, Any]]:
    """The trials the fake runtime saw, in the order they started."""
    return [json.loads(line) for line in log.read_text().splitlines()] if log.exists() else []
