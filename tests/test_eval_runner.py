"""The runner's real subprocess machinery, with a tiny fake trial command (a fake response)."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rich.console import Console

from eval_helpers import fake_command_factory, ran
from hime.eval.__main__ import main
from hime.eval.report import collect_rows
from hime.eval.runner import TrialSpec, grid_specs, hime_run_command, run_grid

QUIET = Console(quiet=True)


def _ran(log: Path) -> list[str]:
    return [f"{r['task']} {r['method']} {r['seed']}" for r in ran(log)]


def test_resume_runs_only_the_unfinished_trials(tmp_path: Path) -> None:
    grid, log = tmp_path / "grid", tmp_path / "ran.log"
    factory = fake_command_factory(log)
    first = grid_specs(["counting"], ["hime", "fifo"], [0, 1])
    outcomes = run_grid(first, grid, jobs=2, command_factory=factory, console=QUIET)
    assert [o.status for o in outcomes] == ["done"] * 4
    assert sorted(_ran(log)) == ["counting fifo 0", "counting fifo 1", "counting hime 0", "counting hime 1"]
    # an interrupted attempt: a directory with a trace but no summary must run again from clean
    interrupted = TrialSpec(task="counting", method="hime", seed=2).directory(grid)
    interrupted.mkdir(parents=True)
    (interrupted / "trace.jsonl").write_text('{"event": "tick_stats", "step": 1, "t": 0}\n{"ev')
    log.unlink()
    bigger = grid_specs(["counting"], ["hime", "fifo"], [0, 1, 2, 3])
    outcomes = run_grid(bigger, grid, jobs=3, command_factory=factory, console=QUIET)
    assert sorted(_ran(log)) == ["counting fifo 2", "counting fifo 3", "counting hime 2", "counting hime 3"]
    assert sum(o.status == "skipped" for o in outcomes) == 4
    assert "tick_stats" not in (interrupted / "trace.jsonl").read_text()
    rows = collect_rows(grid)
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    assert {(r["method_label"], int(r["seed"])) for r in rows} == {(m, s) for m in ("hime", "fifo") for s in range(4)}


def test_a_crashing_trial_is_recorded_and_the_grid_continues(tmp_path: Path) -> None:
    grid, log = tmp_path / "grid", tmp_path / "ran.log"
    specs = grid_specs(["counting"], ["crash", "hime"], [0, 1])
    outcomes = run_grid(specs, grid, jobs=2, command_factory=fake_command_factory(log), console=QUIET)
    status = {(o.spec.method, o.spec.seed): o for o in outcomes}
    assert status[("hime", 0)].status == status[("hime", 1)].status == "done"
    crashed = status[("crash", 0)]
    assert crashed.status == "failed" and crashed.returncode == 1
    assert "boom in the fake runtime" in crashed.error
    failure = json.loads((crashed.spec.directory(grid) / "failed.json").read_text())
    assert failure["returncode"] == 1 and "boom" in failure["stderr_tail"]
    rows = {(r["method_label"], int(r["seed"])): r for r in collect_rows(grid)}
    assert rows[("crash", 1)]["status"] == "failed" and rows[("crash", 1)]["error"] == "no valid summary.json"
    # failed trials are retried on the next invocation
    log.unlink()
    run_grid(specs, grid, jobs=2, command_factory=fake_command_factory(log), console=QUIET)
    assert sorted(_ran(log)) == ["counting crash 0", "counting crash 1"]


def test_a_hanging_trial_is_killed_at_the_timeout(tmp_path: Path) -> None:
    grid = tmp_path / "grid"
    specs = [TrialSpec(task="counting", method="hang", seed=0)]
    [outcome] = run_grid(specs, grid, command_factory=fake_command_factory(tmp_path / "log"),
                         timeout_s=1.0, console=QUIET)
    assert outcome.status == "failed" and "timed out" in outcome.error
    assert outcome.wall_s < 30


HARNESS = r"""
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[3])
from rich.console import Console
from eval_helpers import fake_command_factory
from hime.eval.runner import TrialSpec, run_grid
specs = [TrialSpec(task="counting", method="hang", seed=s) for s in (0, 1, 2)]
run_grid(specs, Path(sys.argv[1]), jobs=2, command_factory=fake_command_factory(Path(sys.argv[2])),
         console=Console(quiet=True))
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_sigterm_ends_the_grid_and_kills_its_trials(tmp_path: Path) -> None:
    log = tmp_path / "ran.log"
    harness = subprocess.Popen([sys.executable, "-c", HARNESS, str(tmp_path / "grid"), str(log),
                                str(Path(__file__).parent)])
    pids: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while len(ran(log)) < 2:  # both slots are running a trial that would hang for a minute
            assert harness.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        pids = [r["pid"] for r in ran(log)]
        harness.send_signal(signal.SIGTERM)
        assert harness.wait(timeout=30) == 128 + signal.SIGTERM
        assert not [p for p in pids if _alive(p)]  # killed and reaped, not orphaned
        assert len(ran(log)) == 2  # the queued third trial never started
    finally:
        harness.kill()
        for p in pids:
            if _alive(p):
                os.kill(p, signal.SIGKILL)


def test_an_unstartable_command_is_a_failed_trial_not_a_crash_of_the_grid(tmp_path: Path) -> None:
    [outcome] = run_grid([TrialSpec(task="counting", method="hime", seed=0)], tmp_path / "g",
                         command_factory=lambda s, d: [str(tmp_path / "no-such-binary")], console=QUIET)
    assert outcome.status == "failed" and "cannot start" in outcome.error


def test_duplicate_trials_and_bad_jobs_are_rejected(tmp_path: Path) -> None:
    spec = TrialSpec(task="counting", method="hime", seed=0)
    with pytest.raises(ValueError, match="share a directory"):
        run_grid([spec, spec], tmp_path)
    with pytest.raises(ValueError, match="jobs"):
        run_grid([spec], tmp_path, jobs=0)


def test_the_real_command_is_the_runtime_cli(tmp_path: Path) -> None:
    spec = TrialSpec(task="rearrangement", method="fifo", seed=7, args=["--max-steps", "300"])
    cmd = hime_run_command(spec, tmp_path / "t")
    assert cmd[:3] == [sys.executable, "-m", "hime.run"]
    assert cmd[3:] == ["--task", "rearrangement", "--method", "fifo", "--seed", "7", "--out",
                       str(tmp_path / "t"), "--max-steps", "300"]
    assert spec.directory(tmp_path) == tmp_path / "trials" / "rearrangement" / "fifo" / "seed7"


def test_cli_runs_the_grid_and_the_sentry_analysis_with_the_runtime_arguments(tmp_path: Path) -> None:
    out, log = tmp_path / "grid", tmp_path / "ran.log"
    argv = ["--tasks", "counting", "--methods", "hime,fifo", "--trials", "2", "--sentry-windows", "1,8",
            "--analysis-trials", "1", "--max-steps", "300", "--jobs", "2", "--no-progress", "--out", str(out)]
    assert main(argv, command_factory=fake_command_factory(log)) == 0
    trials = ran(log)
    assert len(trials) == 4 + 2
    assert all(t["max_steps"] == 300 for t in trials)
    assert sorted(t["set"] for t in trials if t["set"]) == [["sentry_window=1"], ["sentry_window=8"]]
    assert (out / "trials" / "counting" / "fifo" / "seed1" / "summary.json").exists()
    assert (out / "sentry" / "trials" / "counting" / "hime-w8" / "seed0" / "summary.json").exists()
    analyses = (out / "analyses.md").read_text()
    assert "| 1 | 1 | 1 | 0 | 1 | 0 | 0 | 0% | - |" in analyses  # the fake's window-1 Sentry is wrong
    assert "| 8 | 1 | 1 | 1 | 0 | 0 | 0 | 100% | 100% |" in analyses
    assert "for 4 trials run over 1 invocation(s), jobs 2" in (out / "table.md").read_text()
    assert (out / "results.csv").exists()
    invocations = [json.loads(line) for line in (out / "invocations.jsonl").read_text().splitlines()]
    assert invocations[0]["ran"] == 4 and invocations[0]["wall_s"] >= 0
    # run again: everything is finished, nothing runs
    log.unlink()
    assert main(argv, command_factory=fake_command_factory(log)) == 0
    assert ran(log) == []


def test_without_a_terminal_each_trial_logs_a_line_with_its_eta(tmp_path: Path) -> None:
    buffer = io.StringIO()
    console = Console(file=buffer, force_terminal=False, width=200)
    run_grid(grid_specs(["counting"], ["hime"], [0, 1]), tmp_path / "g", console=console,
             command_factory=fake_command_factory(tmp_path / "log"))
    lines = [line for line in buffer.getvalue().splitlines() if line.startswith("[")]
    assert len(lines) == 2 and lines[0].startswith("[1/2] done ") and "ETA" in lines[0]
    assert lines[1].startswith("[2/2] done ") and lines[1].endswith("ETA 0 s")
