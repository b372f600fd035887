"""The run directory: a JSONL event trace, metric counters, and the episode's files.

The trace is the single source the evaluation harness and `report.html` read, so it is written
as events happen (line-buffered, flushed) and survives a crash up to the last line. Images are
referenced by path, never inlined; nothing secret is ever written (keys are not in any event).
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from hime.schema import EpisodeSummary

_SECRET_KEYS = {"api_key", "authorization", "Authorization", "key", "token"}


def default_run_dir(task: str, method: str, root: str | Path = "runs") -> Path:
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    return Path(root) / f"{stamp}-{task}-{method}"


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items() if k not in _SECRET_KEYS}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        raise TypeError("arrays are not traced; save the image and trace its path")
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating,)):
        return float(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if hasattr(value, "model_dump"):
        return _jsonable(value.model_dump(mode="json"))
    if isinstance(value, Path):
        return str(value)
    return value


class Trace:
    """Append-only JSONL events under a run directory, plus counters for the summary."""

    def __init__(self, run_dir: str | Path | None, *, clock_now: Any = None) -> None:
        self.run_dir = Path(run_dir) if run_dir is not None else None
        self._now = clock_now or time.monotonic
        self._lock = threading.Lock()
        self.counts: Counter[str] = Counter()
        self.faults: Counter[str] = Counter()
        self._fh = None
        if self.run_dir is not None:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            (self.run_dir / "frames").mkdir(exist_ok=True)
            self._fh = open(self.run_dir / "trace.jsonl", "a", buffering=1, encoding="utf-8")  # noqa: SIM115

    @property
    def frames_dir(self) -> Path | None:
        return None if self.run_dir is None else self.run_dir / "frames"

    def event(self, event: str, step: int, **fields: Any) -> dict[str, Any]:
        record = {"event": event, "step": int(step), "t": round(float(self._now()), 4), **_jsonable(fields)}
        self.counts[event] += 1
        if self._fh is not None:
            line = json.dumps(record, ensure_ascii=False)
            with self._lock:
                self._fh.write(line + "\n")
        return record

    def fault(self, kind: str, step: int, message: str) -> None:
        self.faults[kind] += 1
        self.event("fault", step, kind=kind, message=message)

    def write_json(self, name: str, data: Any) -> None:
        """Atomically replace a JSON file in the run directory (a crash leaves the old or the new)."""
        if self.run_dir is None:
            return
        path = self.run_dir / name
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(_jsonable(data), indent=2, ensure_ascii=False))
        tmp.replace(path)

    def write_summary(self, summary: EpisodeSummary) -> None:
        self.write_json("summary.json", summary.model_dump(mode="json"))

    def close(self) -> None:
        if self._fh is not None:
            with self._lock:
                self._fh.close()
            self._fh = None


def read_trace(run_dir: str | Path) -> list[dict[str, Any]]:
    """All events of a run; a last line cut by a crash is skipped, not an error."""
    events = []
    path = Path(run_dir) / "trace.jsonl"
    if not path.exists():
        return events
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return events


class LatencyStats:
    """Tick lateness on absolute deadlines: how late each tick started, and ticks missed outright."""

    def __init__(self) -> None:
        self.lateness_s: list[float] = []
        self.missed = 0

    def add(self, lateness_s: float, missed: int = 0) -> None:
        self.lateness_s.append(max(0.0, lateness_s))
        self.missed += missed

    def percentile_ms(self, q: float) -> float:
        if not self.lateness_s:
            return 0.0
        return float(np.percentile(np.asarray(self.lateness_s), q) * 1000.0)
