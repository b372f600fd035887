"""Running a grid of trials: one `python -m hime.run` subprocess per trial, J at a time.

Why subprocesses: each episode owns a MuJoCo thread, an EGL context, a stand-in server and a
chromadb store; a process per trial isolates crashes and leaks, and lets J trials use J cores.
The runner is resumable: a trial whose summary.json parses is finished and skipped; a trial that
crashed leaves `failed.json` (return code, stderr tail) and is run again on the next invocation.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, Field
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from hime.eval.metrics import read_summary

STDERR_TAIL_CHARS = 2000


class TrialSpec(BaseModel):
    """One episode of the grid. Labels name the directories; they differ from task/method for
    the analyses (e.g. method `hime` with `sentry_window = 2` is labelled `hime-w2`)."""

    task: str
    method: str
    seed: int
    task_label: str = ""
    method_label: str = ""
    args: list[str] = Field(default_factory=list)
    """Extra `hime.run` arguments (endpoints, --max-steps, --config ...)."""

    def model_post_init(self, _: object) -> None:
        self.task_label = self.task_label or self.task
        self.method_label = self.method_label or self.method

    def directory(self, out: Path) -> Path:
        return out / "trials" / self.task_label / self.method_label / f"seed{self.seed}"


class TrialOutcome(BaseModel):
    spec: TrialSpec
    status: Literal["done", "skipped", "failed"]
    returncode: int | None = None
    wall_s: float = 0.0
    error: str = ""


CommandFactory = Callable[[TrialSpec, Path], list[str]]


def hime_run_command(spec: TrialSpec, trial_dir: Path) -> list[str]:
    """The real trial: the runtime's CLI, with the same interpreter as the harness."""
    return [sys.executable, "-m", "hime.run", "--task", spec.task, "--method", spec.method,
            "--seed", str(spec.seed), "--out", str(trial_dir), *spec.args]


def trial_env() -> dict[str, str]:
    """The harness's environment, with one BLAS/OpenMP thread per trial unless the user chose:
    J trials already use J cores, and nested thread pools on a small machine only thrash."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(name, "1")
    return env


def is_finished(trial_dir: Path) -> bool:
    return read_summary(trial_dir) is not None


def run_grid(
    specs: Sequence[TrialSpec], out: str | Path, jobs: int = 1,
    command_factory: CommandFactory = hime_run_command, timeout_s: float | None = None,
    console: Console | None = None, progress: bool = True,
) -> list[TrialOutcome]:
    """Run every unfinished trial, `jobs` at a time; return one outcome per spec, in order."""
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    out = Path(out)
    labels = [s.directory(out) for s in specs]
    if len(set(labels)) != len(labels):
        raise ValueError("two trials of the grid share a directory (duplicate task/method/seed)")
    signalled: list[int] = []
    try:
        return asyncio.run(_run_grid(list(specs), out, jobs, command_factory, timeout_s,
                                     console or Console(stderr=True), progress, signalled))
    except asyncio.CancelledError:
        if not signalled:
            raise
        # the running trials were killed; end as the signal would have, so a scheduler sees it
        raise SystemExit(128 + signalled[0]) from None


def _cancel_on_sigterm(signalled: list[int]) -> None:
    """SIGTERM (a batch scheduler, `kill`) cancels the grid like Ctrl-C does, so the trials, each
    in a session of its own that no terminal signal reaches, are killed rather than orphaned."""
    task = asyncio.current_task()
    assert task is not None

    def handler() -> None:
        signalled.append(signal.SIGTERM)
        task.cancel()

    with contextlib.suppress(ValueError, RuntimeError, NotImplementedError):  # not the main thread
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, handler)


async def _run_grid(
    specs: list[TrialSpec], out: Path, jobs: int, command_factory: CommandFactory,
    timeout_s: float | None, console: Console, show: bool, signalled: list[int],
) -> list[TrialOutcome]:
    _cancel_on_sigterm(signalled)
    outcomes: dict[int, TrialOutcome] = {}
    todo = []
    for i, spec in enumerate(specs):
        if is_finished(spec.directory(out)):
            outcomes[i] = TrialOutcome(spec=spec, status="skipped")
        else:
            todo.append(i)
    gate = asyncio.Semaphore(jobs)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("failed {task.fields[failed]}"), TimeElapsedColumn(), TextColumn("ETA"),
               TimeRemainingColumn())
    with Progress(*columns, console=console, disable=not show, transient=False) as bar:
        task_id = bar.add_task(f"trials ({len(outcomes)} already done)", total=len(todo), failed=0)
        failed = 0
        started = time.monotonic()

        async def one(i: int) -> None:
            nonlocal failed
            async with gate:
                outcome = await _run_trial(specs[i], out, command_factory, timeout_s)
            outcomes[i] = outcome
            if outcome.status == "failed":
                failed += 1
                bar.console.print(f"failed {specs[i].directory(out)}: "
                                  f"rc={outcome.returncode} {(outcome.error.strip().splitlines() or [''])[-1]}",
                                  soft_wrap=True, markup=False)
            bar.update(task_id, advance=1, failed=failed)
            finished = sum(1 for j in todo if j in outcomes)
            if show and not bar.console.is_terminal:  # a log file gets one line per trial instead of a bar
                elapsed = time.monotonic() - started
                eta = elapsed / finished * (len(todo) - finished)
                bar.console.print(f"[{finished}/{len(todo)}] {outcome.status} {specs[i].directory(out)} "
                                  f"in {outcome.wall_s:.0f} s; elapsed {elapsed:.0f} s, ETA {eta:.0f} s",
                                  soft_wrap=True, markup=False)

        async with asyncio.TaskGroup() as group:
            for i in todo:
                group.create_task(one(i))
    return [outcomes[i] for i in range(len(specs))]


async def _run_trial(
    spec: TrialSpec, out: Path, command_factory: CommandFactory, timeout_s: float | None
) -> TrialOutcome:
    """One subprocess; its stdout/stderr go to files in the trial directory.

    A left-over directory without a valid summary is an interrupted or crashed attempt: it is
    cleared so the runtime starts from a clean run directory.
    """
    trial_dir = spec.directory(out)
    if trial_dir.exists():
        shutil.rmtree(trial_dir)
    trial_dir.mkdir(parents=True)
    command = command_factory(spec, trial_dir)
    (trial_dir / "spec.json").write_text(spec.model_dump_json(indent=1))
    start = time.monotonic()
    returncode: int | None = None
    timed_out = False
    with open(trial_dir / "stdout.log", "wb") as stdout, open(trial_dir / "stderr.log", "wb") as stderr:
        try:
            proc = await asyncio.create_subprocess_exec(
                *command, stdout=stdout, stderr=stderr, stdin=asyncio.subprocess.DEVNULL,
                start_new_session=True, env=trial_env(),
            )
        except OSError as exc:
            stderr.write(f"cannot start {command[:1]}: {exc}\n".encode())
            proc = None
        if proc is not None:
            try:
                returncode = await asyncio.wait_for(proc.wait(), timeout_s)
            except TimeoutError:
                timed_out = True
                await _kill(proc)
            except asyncio.CancelledError:
                await _kill(proc)
                raise
    wall = time.monotonic() - start
    if not timed_out and is_finished(trial_dir):
        return TrialOutcome(spec=spec, status="done", returncode=returncode, wall_s=wall)
    tail = (trial_dir / "stderr.log").read_bytes()[-STDERR_TAIL_CHARS:].decode("utf-8", "replace")
    reason = f"timed out after {timeout_s} s" if timed_out else "no valid summary.json"
    error = f"{reason}\n{tail}"
    (trial_dir / "failed.json").write_text(json.dumps(
        {"returncode": returncode, "wall_s": wall, "reason": reason, "stderr_tail": tail,
         "command": command}, indent=1))
    return TrialOutcome(spec=spec, status="failed", returncode=returncode, wall_s=wall, error=error)


async def _kill(proc: asyncio.subprocess.Process) -> None:
    """Kill the trial's whole process group (the runtime may have started a stand-in server)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(ProcessLookupError):
        await proc.wait()


def grid_specs(
    tasks: Sequence[str], methods: Sequence[str], seeds: Sequence[int], args: Sequence[str] = (),
) -> list[TrialSpec]:
    """The full cross product, seeds outermost so an interrupted grid has covered every cell."""
    return [TrialSpec(task=t, method=m, seed=s, args=list(args))
            for s in seeds for t in tasks for m in methods]
