"""`python -m hime.run` SIGKILLed mid-episode, then `--resume RUN_DIR`: the memory comes back
whole (every batch the trace reports, at most the turn in flight beyond it), and the episode
continues from its saved step with the same ids."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hime.memory import ContextualMemory


def trace_events(run_dir: Path, kind: str) -> list[dict]:
    path = run_dir / "trace.jsonl"
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            event = json.loads(line)
        except ValueError:
            continue  # a line torn by the kill
        if event.get("event") == kind:
            out.append(event)
    return out


def open_store(run_dir: Path) -> ContextualMemory:
    from hime.memory.embedders import MiniLMEmbedder

    return ContextualMemory.open(run_dir / "memory", embedder=MiniLMEmbedder(), images_dir=run_dir / "frames")


@pytest.mark.slow
def test_kill_9_mid_episode_then_resume(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    cmd = [sys.executable, "-m", "hime.run", "--task", "object_search", "--seed", "0", "--out", str(run_dir)]
    proc = subprocess.Popen([*cmd, "--max-steps", "1500"], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    try:
        while len(trace_events(run_dir, "memory_changed")) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:] if proc.stderr else ""
            assert time.monotonic() < deadline, "no memory written within 120 s"
            time.sleep(0.05)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL

    traced = {i for e in trace_events(run_dir, "memory_changed") for i in e["ids"]}
    with open_store(run_dir) as mem:
        before = {r.id: r for r in mem.records(include_deleted=True)}
    assert traced <= set(before)  # nothing the run reported as written is lost
    state = json.loads((run_dir / "state.json").read_text())
    saved_step = state["step"]

    resumed = subprocess.run([*cmd[:3], "--resume", str(run_dir), "--max-steps", str(saved_step + 60)],
                             env=env, capture_output=True, timeout=180)
    assert resumed.returncode == 0, resumed.stderr.decode()[-2000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["steps"] >= saved_step + 50 and summary["task"] == "object_search"
    with open_store(run_dir) as mem:
        after = {r.id: r for r in mem.records(include_deleted=True)}
        assert summary["memory_size"] == len(mem)
    for rid, old in before.items():  # same ids, same facts; a resumed turn may only extend history
        new = after[rid]
        assert new.history[: len(old.history)] == old.history
    assert all(rid > max(before) for rid in set(after) - set(before))
