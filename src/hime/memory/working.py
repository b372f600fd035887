"""Working memory: the recent composite frames the Sentry and Planner look at.

A bounded ring keeps memory flat over a 2000-step episode; the Planner's uniform sample over the
current subtask is kept separately (a reservoir-like stride sample) so a long subtask does not
push its own beginning out of the ring before the Planner sees it.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from hime.schema import Frame, Observation


def composite(obs: Observation, left: str = "wrist", right: str = "front") -> np.ndarray:
    """The paper's layout: wrist view left, third-person view right, side by side."""
    try:
        a, b = obs.images[left], obs.images[right]
    except KeyError as exc:
        raise KeyError(f"observation has cameras {sorted(obs.images)}, needs {left!r} and {right!r}") from exc
    if a.shape[0] != b.shape[0]:
        raise ValueError(f"camera heights differ: {left} {a.shape} vs {right} {b.shape}")
    return np.ascontiguousarray(np.hstack([a, b]))


class WorkingMemory:
    """Recent frames for the Sentry, and a bounded uniform sample of the current subtask's frames.

    The subtask sample keeps at most `keep` frames by thinning (drop every other frame, double
    the stride) whenever it fills, so any subtask length is covered end to end in bounded memory.
    """

    def __init__(self, window: int = 8, keep: int = 32) -> None:
        self._recent: deque[Frame] = deque(maxlen=max(window, 1) * 4)
        self._window = window
        self._keep = max(keep, 2)
        self._segment: list[Frame] = []
        self._stride = 1
        self._seen = 0
        self.subtask_index = 0

    def add(self, frame: Frame) -> None:
        self._recent.append(frame)
        if self._seen % self._stride == 0:
            self._segment.append(frame)
            if len(self._segment) >= 2 * self._keep:
                self._segment = self._segment[::2]
                self._stride *= 2
        self._seen += 1

    def start_subtask(self, index: int) -> None:
        """A new current subtask: the Planner's sample restarts from here."""
        self.subtask_index = index
        self._segment = []
        self._stride = 1
        self._seen = 0

    def window(self, n: int | None = None, *, current_only: bool = False) -> list[Frame]:
        """The last n frames (the Sentry's h_s = 8 by default), oldest first.

        `current_only` keeps only frames of the current subtask: the Sentry judges whether *this*
        subtask is done, and the end of the previous one (an object just released) looks done.
        """
        n = self._window if n is None else n
        frames = list(self._recent)
        if current_only:
            frames = [f for f in frames if f.subtask_index == self.subtask_index]
        return frames[-n:] if n > 0 else []

    def latest(self) -> Frame | None:
        return self._recent[-1] if self._recent else None

    def subtask_sample(self, n: int) -> list[Frame]:
        """Up to n frames spread uniformly over the current subtask, always ending at the latest."""
        frames = list(self._segment)
        last = self.latest()
        if last is not None and (not frames or frames[-1].step != last.step):
            frames.append(last)
        if len(frames) <= n:
            return frames
        idx = np.linspace(0, len(frames) - 1, n).round().astype(int)
        return [frames[i] for i in idx]

    def sample(self, mode: str, n: int) -> list[Frame]:
        """Frames for a Planner request by the method's frame mode (subtask / recent / latest)."""
        if mode == "subtask":
            return self.subtask_sample(n)
        if mode == "recent":
            return self.window(n)
        last = self.latest()
        return [] if last is None else [last]
