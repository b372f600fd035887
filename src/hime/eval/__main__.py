"""`python -m hime.eval`: run the paper's experiment grid and its analyses, then report them.

    python -m hime.eval --tasks all --methods all --trials 20 --out runs/grid --jobs 2
    python -m hime.eval --tasks all --methods none --seeds 0,1,2 --sentry-windows 1,2,4,8 --out runs/grid
    python -m hime.eval --report-only --out runs/grid
    python -m hime.eval ... -- --planner-url http://host:8000/v1 --planner-model gpt-4o

Arguments after `--` go to every `python -m hime.run` unchanged (endpoints, policy, robot), so
the same grid runs on the simulator's stand-in or on any endpoint set.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from rich.console import Console

from hime.config import METHODS
from hime.eval.report import (
    collect_rows,
    latency_report,
    scalability_report,
    sentry_window_report,
    write_grid_report,
    write_results_csv,
)
from hime.eval.runner import CommandFactory, TrialOutcome, TrialSpec, grid_specs, hime_run_command, run_grid

TASKS = ("object_search", "counting", "rearrangement")
SCALABILITY_TASK = "object_search"


def sentry_window_args(window: int) -> list[str]:
    """The runtime's per-field override (`hime.run --set FIELD=VALUE`)."""
    return ["--set", f"sentry_window={window}"]


def rounds_args(rounds: int) -> list[str]:
    """How `hime.run` is asked for a multi-round Object Search."""
    return ["--rounds", str(rounds)]


def _list(text: str, known: Sequence[str], what: str) -> list[str]:
    if text == "all":
        return list(known)
    if text in ("none", ""):
        return []
    items = [x.strip() for x in text.split(",") if x.strip()]
    unknown = [x for x in items if x not in known]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown {what}: {', '.join(unknown)}; known: {', '.join(known)}")
    return items


def _ints(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"not a list of integers: {text!r}") from exc
    if any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"negative value in {text!r}")
    return values


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m hime.eval", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default="all", help=f"comma list or 'all' ({', '.join(TASKS)})")
    p.add_argument("--methods", default="all", help="comma list, 'all' or 'none' (only the analyses)")
    seeds = p.add_mutually_exclusive_group()
    seeds.add_argument("--trials", type=int, help="seeds 0..N-1")
    seeds.add_argument("--seeds", type=_ints, help="comma list of seeds")
    p.add_argument("--out", type=Path, required=True, help="grid directory (resumable)")
    p.add_argument("--jobs", type=int, default=1, help="trials in parallel")
    p.add_argument("--max-steps", type=int, help="passed to every trial")
    p.add_argument("--timeout", type=float, default=3600.0, help="seconds before a trial is killed")
    p.add_argument("--sentry-windows", type=_ints, default=[],
                   help="run the Sentry window analysis with these window lengths (paper: 1,2,4,8)")
    p.add_argument("--rounds", type=_ints, default=[],
                   help="run the memory scalability analysis on Object Search with these rounds (paper: 1,2,3)")
    p.add_argument("--analysis-trials", type=int,
                   help="seeds 0..N-1 for the analyses (default: the grid's seeds)")
    p.add_argument("--report-only", action="store_true", help="rebuild the reports from --out, run nothing")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("run_args", nargs=argparse.REMAINDER, help="after `--`: arguments for hime.run")
    return p


def main(argv: Sequence[str] | None = None, command_factory: CommandFactory = hime_run_command) -> int:
    """The CLI; `command_factory` turns a trial into its command line (a test may answer it)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        tasks = _list(args.tasks, TASKS, "task")
        methods = _list(args.methods, list(METHODS), "method")
    except argparse.ArgumentTypeError as exc:
        parser.error(str(exc))
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    run_args = list(args.run_args or [])
    if run_args[:1] == ["--"]:
        run_args = run_args[1:]
    if args.max_steps is not None:
        run_args += ["--max-steps", str(args.max_steps)]
    out: Path = args.out
    console = Console(stderr=True)
    needs_runs = not args.report_only and (methods or args.sentry_windows or args.rounds)
    if needs_runs and args.trials is None and args.seeds is None:
        parser.error("give --trials N or --seeds LIST (or --report-only)")
    seeds = list(range(args.trials)) if args.trials is not None else (args.seeds or [])
    analysis_seeds = list(range(args.analysis_trials)) if args.analysis_trials is not None else seeds

    failed = 0
    if not args.report_only:
        out.mkdir(parents=True, exist_ok=True)
        grids: list[tuple[Path, list[TrialSpec]]] = []
        if methods:
            grids.append((out, grid_specs(tasks, methods, seeds, run_args)))
        if args.sentry_windows:
            grids.append((out / "sentry", [TrialSpec(task=t, method="hime", seed=s, method_label=f"hime-w{k}",
                                           args=[*sentry_window_args(k), *run_args])
                                 for s in analysis_seeds for t in tasks for k in args.sentry_windows]))
        if args.rounds:
            grids.append((out / "scalability", [
                TrialSpec(task=SCALABILITY_TASK, method="hime", seed=s, task_label=f"{SCALABILITY_TASK}-r{k}",
                          args=[*rounds_args(k), *run_args])
                for s in analysis_seeds for k in args.rounds]))
        for grid_dir, specs in grids:
            console.print(f"[bold]{grid_dir}[/bold]: {len(specs)} trials, {args.jobs} at a time")
            started = time.monotonic()
            outcomes = run_grid(specs, grid_dir, jobs=args.jobs, timeout_s=args.timeout, console=console,
                                progress=not args.no_progress, command_factory=command_factory)
            _log_invocation(grid_dir, outcomes, time.monotonic() - started, args.jobs)
            failed += sum(o.status == "failed" for o in outcomes)

    written = []
    if (out / "trials").is_dir():
        written += write_grid_report(out)
    analyses = []
    sentry_dir = out / "sentry"
    if (sentry_dir / "trials").is_dir():
        windows = args.sentry_windows or sorted(
            {int(p.name.rsplit("-w", 1)[1]) for p in (sentry_dir / "trials").glob("*/hime-w*")})
        table, png = sentry_window_report(sentry_dir, windows)
        written.append(write_results_csv(collect_rows(sentry_dir), sentry_dir / "results.csv"))
        analyses.append("## Sentry precision / recall vs window length\n\n"
                        "\"done\" is the positive class; truth is the simulator's check of the current "
                        "subtask at the moment of the verdict. Verdicts pooled over all trials.\n\n" + table)
        written += [p for p in (png,) if p is not None]
    scal_dir = out / "scalability"
    if (scal_dir / "trials").is_dir():
        analyses.append("## Memory scalability (multi-round Object Search, hime)\n\n" + scalability_report(scal_dir))
        written.append(write_results_csv(collect_rows(scal_dir), scal_dir / "results.csv"))
    latency_dirs = [d for d in (out, sentry_dir, scal_dir) if (d / "trials").is_dir()]
    if latency_dirs:
        analyses.append("## Planner latency per endpoint (end-to-end over complete calls)\n\n"
                        + latency_report(latency_dirs))
    if analyses:
        (out / "analyses.md").write_text("# Analyses\n\n" + "\n".join(analyses))
        written.append(out / "analyses.md")
    for path in written:
        console.print(f"wrote {path}")
    if failed:
        console.print(f"[red]{failed} trial(s) failed[/red]: see failed.json in their directories; "
                      "run the same command again to retry them")
    return 1 if failed else 0


def _log_invocation(grid_dir: Path, outcomes: list[TrialOutcome], wall_s: float, jobs: int) -> None:
    """One line per invocation in GRID/invocations.jsonl: the wall time of the grid as it ran."""
    ran = [o for o in outcomes if o.status != "skipped"]
    record = {"finished": datetime.now(UTC).isoformat(timespec="seconds"), "code": _code_version(),
              "wall_s": round(wall_s, 1),
              "jobs": jobs, "trials": len(outcomes), "ran": len(ran),
              "failed": sum(o.status == "failed" for o in outcomes),
              "trial_wall_s_mean": round(sum(o.wall_s for o in ran) / len(ran), 2) if ran else None}
    with (grid_dir / "invocations.jsonl").open("a") as f:
        f.write(json.dumps(record) + "\n")


def _code_version() -> str | None:
    """The git commit of the code the trials ran (with `+dirty` for uncommitted changes), so a
    table can be traced to the code that made it; None outside a checkout."""
    root = Path(__file__).resolve().parents[3]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("+dirty" if dirty else "")


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # the running trials were killed (runner._run_trial); finished ones stay
        print("interrupted: the next invocation with the same --out resumes", file=sys.stderr)
        sys.exit(130)
