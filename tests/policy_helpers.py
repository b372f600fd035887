"""Shared pieces of the policy tests: a slow policy whose chunks say where they came from.

`CountingPolicy` is a real Policy object (only its answers are made up): action i of the chunk
inferred from an observation at step s is `[s + i, s, task_id, ...]`, so a test can tell, for
every executed action, whether it was aligned to its tick (column 0 == tick) and which
observation and task produced it.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from hime.schema import ACTION_DIM, Observation

TINY = np.zeros((8, 8, 3), dtype=np.uint8)


def obs_at(step: int, period: float = 0.1) -> Observation:
    return Observation(images={"front": TINY, "wrist": TINY}, state=np.zeros(ACTION_DIM), step=step,
                       t=step * period)


class CountingPolicy:
    def __init__(self, latency_s: float = 0.0, horizon: int = 10, fail_on_calls: set[int] | None = None) -> None:
        self.latency_s = latency_s
        self.horizon = horizon
        self.fail_on_calls = fail_on_calls or set()
        self.calls: list[tuple[int, str]] = []
        self.resets = 0
        self.task_ids: dict[str, int] = {}
        self._busy = threading.Lock()
        self.overlapped = False  # set if two infer() calls ever ran at once

    def reset(self) -> None:
        self.resets += 1

    def infer(self, obs: Observation, task: str) -> np.ndarray:
        if not self._busy.acquire(blocking=False):
            self.overlapped = True
            self._busy.acquire()
        try:
            n = len(self.calls)
            self.calls.append((obs.step, task))
            if self.latency_s:
                time.sleep(self.latency_s)
            if n in self.fail_on_calls:
                raise RuntimeError(f"injected failure on call {n}")
            tid = self.task_ids.setdefault(task, len(self.task_ids) + 1)
            chunk = np.zeros((self.horizon, ACTION_DIM))
            chunk[:, 0] = obs.step + np.arange(self.horizon)
            chunk[:, 1] = obs.step
            chunk[:, 2] = tid
            return chunk
        finally:
            self._busy.release()
