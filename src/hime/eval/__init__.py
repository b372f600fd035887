"""The evaluation harness: run trials of the paper's grid, score them, report them.

`python -m hime.eval` is the command line; these are the pieces a research script can reuse.
"""

from hime.eval.flat_keyframes import cluster_keyframes
from hime.eval.metrics import (
    Confusion,
    Interval,
    latency_stats,
    mean_ci,
    planner_calls,
    read_summary,
    read_trace,
    sentry_confusion,
    trace_metrics,
)
from hime.eval.report import collect_rows, write_grid_report, write_report_html
from hime.eval.runner import TrialOutcome, TrialSpec, grid_specs, hime_run_command, run_grid

__all__ = [
    "Confusion",
    "Interval",
    "TrialOutcome",
    "TrialSpec",
    "cluster_keyframes",
    "collect_rows",
    "grid_specs",
    "hime_run_command",
    "latency_stats",
    "mean_ci",
    "planner_calls",
    "read_summary",
    "read_trace",
    "run_grid",
    "sentry_confusion",
    "trace_metrics",
    "write_grid_report",
    "write_report_html",
]
