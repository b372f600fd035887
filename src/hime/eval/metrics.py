"""Metrics of one episode and of a grid of episodes, as the paper defines them.

The harness reads only what a run directory holds (summary.json, trace.jsonl), so a researcher can
score runs made anywhere: on the simulator, on the robot, against any endpoint. The per-episode
figures recomputed from the trace are the same quantities summary.json reports; the tests check
both on hand-made traces so that a runtime bug in one shows up as a disagreement.

Definitions (paper, appendix "Evaluation"):
- task progress: completed ground-truth subtasks / all ground-truth subtasks, from the world's
  state (`gt_progress` events), never from the plan's own claims;
- API calls per subtask: HTTP requests to the Planner endpoint / ground-truth subtasks;
- memory hit rate: of the memory checks made before memory-dependent subtasks, the fraction where
  memory held the required facts; undefined (None) when no check was needed;
- Sentry precision/recall with "done" as the positive class, against the simulator's truth;
- Planner latency: end-to-end over complete Planner calls (both turns of the two-turn protocol).

95% intervals are Student-t intervals on the mean, `mean +- t(0.975, n-1) * sd / sqrt(n)` with the
sample standard deviation (ddof=1): trials are few (20 in the paper), so the normal 1.96 would be
too narrow. scipy provides the t quantile. The interval is clipped to the metric's range
(progress and hit rate in [0, 1], counts >= 0), so it is asymmetric near the ends.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ValidationError

from hime.schema import EpisodeSummary

log = logging.getLogger(__name__)

Event = dict[str, Any]

TABLE_METRICS: tuple[str, ...] = ("task_progress", "api_calls_per_subtask", "memory_hit_rate", "memory_size")
"""The columns of table.md, in the paper's order (progress, API calls, memory hit, memory size)."""


# --------------------------------------------------------------------------------------------
# reading a run directory


def read_trace(run_dir: str | Path) -> list[Event]:
    """The events of trace.jsonl, in order.

    A trial killed mid-write leaves a truncated last line; that line is dropped with a warning
    rather than failing the whole report. A corrupt line elsewhere means the file is not a trace
    the runtime wrote, and that is an error.
    """
    path = Path(run_dir) / "trace.jsonl"
    lines = path.read_text().splitlines()
    events: list[Event] = []
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            event = json.loads(line)
        except json.JSONDecodeError as exc:
            if number == len(lines):
                log.warning("%s: dropping truncated last line %d", path, number)
                break
            raise ValueError(f"{path}:{number}: not JSON: {exc}") from exc
        if not isinstance(event, dict) or "event" not in event:
            raise ValueError(f"{path}:{number}: an event needs an 'event' key")
        events.append(event)
    return events


def read_summary(run_dir: str | Path) -> EpisodeSummary | None:
    """summary.json as the contract model, or None when it is missing or unreadable.

    None (not an exception) because the runner uses this to decide whether a trial is finished: a
    half-written summary means the trial must run again.
    """
    path = Path(run_dir) / "summary.json"
    try:
        return EpisodeSummary.model_validate_json(path.read_text())
    except (OSError, ValidationError) as exc:
        if path.exists():
            log.warning("%s: unreadable summary (%s)", path, exc)
        return None


def events_of(events: Iterable[Event], kind: str) -> list[Event]:
    return [e for e in events if e.get("event") == kind]


# --------------------------------------------------------------------------------------------
# per-episode metrics from a trace


def gt_progress(events: Sequence[Event]) -> tuple[int, int]:
    """(done, total) ground-truth subtasks at the last `gt_progress` event; (0, 0) when none."""
    marks = events_of(events, "gt_progress")
    if not marks:
        return 0, 0
    last = marks[-1]
    return int(last["done"]), int(last["total"])


def task_progress(events: Sequence[Event]) -> float:
    done, total = gt_progress(events)
    return done / total if total else 0.0


def request_events(events: Sequence[Event]) -> list[Event]:
    """The events that stand for HTTP requests to the Planner.

    The runtime traces each request as `planner_request` (latency, tokens, attempts) and each
    logical turn as `planner_turn`; a trace without `planner_request` events (an older or another
    runtime) carries the request fields on `planner_turn` itself. Turns without a latency (the
    oracle's, which asks no model) are not requests.
    """
    requests = events_of(events, "planner_request")
    if requests:
        return requests
    return [e for e in events_of(events, "planner_turn") if "latency_s" in e]


def planner_requests(events: Sequence[Event]) -> int:
    """HTTP requests to the Planner: one per request event, plus retries reported as `attempts`."""
    return sum(int(e.get("attempts") or 1) for e in request_events(events))


def api_calls_per_subtask(events: Sequence[Event]) -> float:
    _, total = gt_progress(events)
    return planner_requests(events) / total if total else 0.0


def memory_hit_rate(events: Sequence[Event]) -> float | None:
    needed = [e for e in events_of(events, "memory_check") if e.get("needed", True)]
    if not needed:
        return None
    return sum(1 for e in needed if e.get("hit")) / len(needed)


def memory_size(events: Sequence[Event]) -> int:
    """Records alive at the end: the last `memory_changed` size, else a replay of the `memory_op`s
    (CREATE adds its id, DELETE removes it; an eviction is a DELETE)."""
    changes = events_of(events, "memory_changed")
    if changes and "size" in changes[-1]:
        return int(changes[-1]["size"])
    alive: set[Any] = set()
    for e in events_of(events, "memory_op"):
        op = str(e.get("op", "")).upper()
        if op == "CREATE":
            alive.add(e.get("id"))
        elif op == "DELETE":
            alive.discard(e.get("id"))
    return len(alive)


def trace_metrics(events: Sequence[Event]) -> dict[str, float | int | None]:
    """The summary.json metrics recomputed from a trace (to cross-check a runtime's summary)."""
    done, total = gt_progress(events)
    return {
        "subtasks_total": total,
        "subtasks_done": done,
        "task_progress": task_progress(events),
        "planner_requests": planner_requests(events),
        "api_calls_per_subtask": api_calls_per_subtask(events),
        "sentry_requests": len(events_of(events, "sentry_request")),
        "memory_hit_rate": memory_hit_rate(events),
        "memory_size": memory_size(events),
    }


# --------------------------------------------------------------------------------------------
# intervals


class Interval(BaseModel):
    """Mean and its two-sided t-interval; low/high are NaN when n < 2 (no spread to estimate)."""

    n: int
    mean: float
    low: float
    high: float
    confidence: float = 0.95

    @property
    def half_width(self) -> float:
        return (self.high - self.low) / 2


METRIC_BOUNDS: dict[str, tuple[float, float]] = {
    "task_progress": (0.0, 1.0), "memory_hit_rate": (0.0, 1.0),
    "api_calls_per_subtask": (0.0, math.inf), "memory_size": (0.0, math.inf),
}
"""The range each metric lives in; an interval is clipped to it (a progress of 103% is not a
possible value, and with few, spread trials the t-interval reaches past the ends)."""


def mean_ci(
    values: Iterable[float | None], confidence: float = 0.95,
    bounds: tuple[float, float] = (-math.inf, math.inf),
) -> Interval:
    """t-interval on the mean of the non-None values (None = metric undefined for that trial),
    clipped to `bounds`."""
    xs = np.array([float(v) for v in values if v is not None and not _isnan(v)], dtype=float)
    n = len(xs)
    if n == 0:
        return Interval(n=0, mean=math.nan, low=math.nan, high=math.nan, confidence=confidence)
    mean = float(xs.mean())
    if n < 2:
        return Interval(n=1, mean=mean, low=math.nan, high=math.nan, confidence=confidence)
    sem = float(xs.std(ddof=1)) / math.sqrt(n)
    from scipy import stats  # a second of import: only intervals need it

    half = float(stats.t.ppf(0.5 + confidence / 2, df=n - 1)) * sem
    low, high = max(bounds[0], mean - half), min(bounds[1], mean + half)
    return Interval(n=n, mean=mean, low=low, high=high, confidence=confidence)


def _isnan(v: Any) -> bool:
    return isinstance(v, float) and math.isnan(v)


# --------------------------------------------------------------------------------------------
# grids: rows of results.csv grouped by (task, method)


class GroupStats(BaseModel):
    task: str
    method: str
    trials: int
    failed: int
    faulted: int = 0
    """Scored trials whose episode ended in a fault (endpoint down, robot error): shown beside
    the scores because a grid full of them measures the setup, not the memory design."""
    metrics: dict[str, Interval]


def group_stats(
    rows: Sequence[Mapping[str, Any]], metrics: Sequence[str] = TABLE_METRICS,
    task_key: str = "task_label", method_key: str = "method_label",
) -> dict[tuple[str, str], GroupStats]:
    """Per (task, method): intervals of each metric over the finished trials.

    Failed trials (the process crashed, no summary) are counted but not scored: a crash of the
    harness or runtime says nothing about a memory design. An episode that ended in a fault did
    produce a summary and is scored like any other.
    """
    groups: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for row in rows:
        groups.setdefault((str(row[task_key]), str(row[method_key])), []).append(row)
    out: dict[tuple[str, str], GroupStats] = {}
    for key, members in groups.items():
        ok = [r for r in members if r.get("status", "ok") == "ok"]
        out[key] = GroupStats(
            task=key[0], method=key[1], trials=len(ok), failed=len(members) - len(ok),
            faulted=sum(1 for r in ok if r.get("terminated") == "fault"),
            metrics={m: mean_ci((_number(r.get(m)) for r in ok), bounds=METRIC_BOUNDS.get(m, _UNBOUNDED))
                     for m in metrics},
        )
    return out


_UNBOUNDED = (-math.inf, math.inf)


def _number(value: Any) -> float | None:
    if value is None or value == "":
        return None
    return float(value)


# --------------------------------------------------------------------------------------------
# Sentry precision / recall


class Confusion(BaseModel):
    """Sentry verdicts against the truth, "done" being the positive class."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    tn: int = 0

    def __add__(self, other: Confusion) -> Confusion:
        return Confusion(tp=self.tp + other.tp, fp=self.fp + other.fp, fn=self.fn + other.fn,
                         tn=self.tn + other.tn)

    @property
    def total(self) -> int:
        return self.tp + self.fp + self.fn + self.tn

    @property
    def precision(self) -> float | None:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else None

    @property
    def recall(self) -> float | None:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else None


def sentry_confusion(events: Sequence[Event]) -> Confusion:
    """Counts over the `sentry_verdict` events that carry the simulator's `truth`.

    Verdicts without a truth (a real robot, or a verdict the runtime could not label) are left
    out rather than guessed.
    """
    c = Confusion()
    for e in events_of(events, "sentry_verdict"):
        truth = e.get("truth")
        if truth is None:
            continue
        done = bool(e.get("done"))
        c = c + Confusion(tp=int(done and truth), fp=int(done and not truth),
                          fn=int(not done and truth), tn=int(not done and not truth))
    return c


# --------------------------------------------------------------------------------------------
# Planner latency and tokens


class PlannerCall(BaseModel):
    """One complete Planner invocation: its requests' latencies and tokens summed (`turns` counts
    requests, so a re-ask shows as an extra turn)."""

    endpoint: str
    turns: int
    latency_s: float
    prompt_tokens: int
    completion_tokens: int


def planner_calls(events: Sequence[Event]) -> list[PlannerCall]:
    """Group the request events into complete invocations.

    A `planner_invocation` event opens a call and every request until the next one belongs to
    it (both turns, and re-asks after a protocol error: the paper's latency is end-to-end). In a
    trace without invocation events a request numbered turn 1 (or unnumbered) opens a call.
    """
    has_markers = any(e.get("event") == "planner_invocation" for e in events)
    requests = {id(e) for e in request_events(events)}
    calls: list[PlannerCall] = []
    open_call = False
    for e in events:
        if e.get("event") == "planner_invocation":
            open_call = False
            continue
        if id(e) not in requests:
            continue
        endpoint = str(e.get("endpoint") or e.get("model") or "unknown")
        turn = e.get("turn")
        starts = not has_markers and (turn is None or str(turn) == "1")
        latency = float(e.get("latency_s") or 0.0)
        prompt = int(e.get("prompt_tokens") or 0)
        completion = int(e.get("completion_tokens") or 0)
        if open_call and not starts and calls:
            last = calls[-1]
            calls[-1] = PlannerCall(endpoint=last.endpoint, turns=last.turns + 1,
                                    latency_s=last.latency_s + latency,
                                    prompt_tokens=last.prompt_tokens + prompt,
                                    completion_tokens=last.completion_tokens + completion)
        else:
            calls.append(PlannerCall(endpoint=endpoint, turns=1, latency_s=latency,
                                     prompt_tokens=prompt, completion_tokens=completion))
        open_call = True
    return calls


class LatencyStats(BaseModel):
    endpoint: str
    calls: int
    p50_s: float
    p90_s: float
    p99_s: float
    mean_completion_tokens: float
    mean_turns: float


def latency_stats(calls: Sequence[PlannerCall]) -> list[LatencyStats]:
    """Per endpoint: latency percentiles (linear interpolation) and mean completion tokens per call."""
    by_endpoint: dict[str, list[PlannerCall]] = {}
    for call in calls:
        by_endpoint.setdefault(call.endpoint, []).append(call)
    out = []
    for endpoint, group in sorted(by_endpoint.items()):
        lat = np.array([c.latency_s for c in group])
        p50, p90, p99 = (float(np.percentile(lat, q)) for q in (50, 90, 99))
        out.append(LatencyStats(
            endpoint=endpoint, calls=len(group), p50_s=p50, p90_s=p90, p99_s=p99,
            mean_completion_tokens=float(np.mean([c.completion_tokens for c in group])),
            mean_turns=float(np.mean([c.turns for c in group])),
        ))
    return out
