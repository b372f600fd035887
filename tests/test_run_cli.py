"""`python -m hime.run` as a user runs it: exit codes, and a short real episode on the simulator."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hime.config import AgentConfig, ConfigError
from hime.run import build_parser, make_config


def run_cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "hime.run", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_bad_arguments_exit_2() -> None:
    assert run_cli("--task", "juggling").returncode == 2
    res = run_cli("--task", "counting", "--method", "nonsense", "--no-live")
    assert res.returncode == 2 and "unknown method" in res.stderr


def test_bad_config_file_exits_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("sentry_every = -3\n")
    res = run_cli("--task", "counting", "--config", str(bad), "--no-live")
    assert res.returncode == 2 and "sentry_every" in res.stderr


def test_config_overrides_and_endpoint_flags(tmp_path: Path) -> None:
    toml = tmp_path / "c.toml"
    toml.write_text('method = "fifo"\nsentry_every = 5\n[planner]\nmodel = "gpt-4o"\n')
    args = build_parser().parse_args(["--task", "counting", "--config", str(toml), "--set", "sentry_window=4",
                                      "--planner-url", "http://127.0.0.1:9/v1"])
    cfg = make_config(args, "fifo")
    assert cfg.method == "fifo" and cfg.memory_budget == 8 and cfg.sentry_every == 5 and cfg.sentry_window == 4
    assert cfg.planner.model == "gpt-4o" and cfg.planner.url == "http://127.0.0.1:9/v1"
    assert cfg.sentry.url == "http://127.0.0.1:9/v1"  # the Sentry asks the one endpoint given
    with pytest.raises(ConfigError):
        make_config(build_parser().parse_args(["--task", "counting", "--set", "nope"]), "hime")
    with pytest.raises(ConfigError):
        AgentConfig.preset("hime", execute_steps=20)


def test_dead_endpoint_is_a_clear_error_exit_1(tmp_path: Path) -> None:
    res = run_cli("--task", "counting", "--planner-url", "http://127.0.0.1:9/v1", "--out", str(tmp_path / "r"),
                  "--no-live", timeout=120)
    assert res.returncode == 1
    assert "127.0.0.1:9" in res.stderr and "Traceback" not in res.stderr


@pytest.mark.slow
def test_short_episode_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "run"
    res = run_cli("--task", "counting", "--seed", "1", "--max-steps", "300", "--out", str(out), "--no-live")
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["task"] == "counting" and summary["steps"] <= 300
    assert summary["planner_requests"] >= 2 and summary["sentry_requests"] >= 1
    assert summary["subtasks_done"] >= 1
    events = [json.loads(line) for line in (out / "trace.jsonl").read_text().splitlines()]
    kinds = {e["event"] for e in events}
    assert {"planner_turn", "sentry_verdict", "memory_op", "episode_end"} <= kinds
    assert all({"event", "step", "t"} <= e.keys() for e in events)
    assert (out / "report.html").exists()
    assert any((out / "frames").iterdir())


@pytest.mark.slow
def test_rounds_share_one_memory(tmp_path: Path) -> None:
    out = tmp_path / "rounds"
    res = run_cli("--task", "object_search", "--seed", "3", "--rounds", "2", "--max-steps", "80", "--out", str(out),
                  "--no-live")
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 160 and summary["subtasks_total"] == 12
    events = [json.loads(line) for line in (out / "trace.jsonl").read_text().splitlines()]
    assert [e["seed"] for e in events if e["event"] == "episode_start"] == [3, 1003]
    ops = [e for e in events if e["event"] == "memory_op" and e["op"] == "CREATE"]
    assert len({e["id"] for e in ops}) == len(ops)  # ids keep counting across rounds: one store
    assert all(e["image"] is None or not e["image"].startswith("/") for e in ops)
