"""Action-chunk scheduling between a blocking `Policy` and a fixed-rate control loop.

A VLA predicts H actions per inference and the robot runs only the first K open-loop (the paper:
10 predicted, 5 executed, at 10 Hz, so a new chunk every 0.5 s). Called naively, every K-th control
tick waits for a whole inference, which at 100-600 ms is 1-6 missed ticks per chunk. So, as
openpi-client's `ActionChunkBroker` composes with a policy and LeRobot's async client keeps an
action queue, the scheduler:

* keeps the whole chunk queued (the H-K actions past the open-loop window are a buffer, executed
  only if the next chunk is late);
* starts the next inference early, from the *latest* observation, when the ticks left before the
  chunk's window ends fall to the measured inference latency plus one tick;
* aligns an arriving chunk to the ticks executed since its observation (drops the first `elapsed`
  actions: they belong to the past) and replaces, or blends with, what is still queued.

Ticks are counted by calls to `next_action`, not by time: the chunk inferred at tick t holds the
actions for ticks t, t+1, ... whatever wall time the control loop took.

Inference runs on one dedicated worker thread: a policy (a torch module, a websocket) is usually not
thread-safe, and one inference at a time is also what a GPU serves best. The thread is never the
event loop's.

On the simulated clock (`simulated=True`) an episode must not depend on how fast this machine
infers, so nothing overlaps: the inference is awaited inline at the prefetch point (virtual time
stands still while the Executor is busy), and `sim_latency_steps` models the latency in control
steps deterministically: the chunk computed from tick t's observation enters the queue at tick
t + sim_latency_steps, aligned exactly as a late chunk on the wall clock would be.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict

from hime.errors import HimeError, PolicyError
from hime.protocols import Policy
from hime.schema import ACTION_DIM, Observation

log = logging.getLogger(__name__)

Blend = Literal["latest", "weighted_average"]

OLD_WEIGHT = 0.3
"""LeRobot async inference's `weighted_average`: 0.3 * old + 0.7 * new on overlapping timesteps."""

_LATENCY_WINDOW = 5
"""Recent inference latencies the prefetch lead is computed from (their max: a slow outlier must
not cause a stall on the next chunk)."""


class ChargeClock(Protocol):
    """The part of `hime.clock.SimClock` a simulated stall needs."""

    async def charge(self, seconds: float) -> None: ...


class ChunkStats(BaseModel):
    """One chunk's life, for the trace: when it was asked for, how long it took, how it was merged."""

    model_config = ConfigDict(frozen=True)

    task: str
    obs_step: int
    """`Observation.step` of the observation the chunk was inferred from."""
    tick_requested: int
    """Scheduler tick (calls to `next_action` since the last reset) at which inference started."""
    tick_arrived: int
    latency_s: float
    """Time `Policy.infer` took in the worker thread (wall seconds, also in simulated mode)."""
    queue_len: int
    """Actions of the previous chunk still queued when this one arrived."""
    dropped: int
    """Leading actions dropped because their ticks had already been executed."""
    queued: int
    """Actions this chunk put in the queue."""
    blended: int
    """Of those, how many were averaged with old actions (0 with `blend="latest"`)."""
    waited_s: float
    """How long the control loop waited for this chunk (0 when it arrived in the background)."""
    cold: bool
    """First chunk after a reset: waiting for it is a start-up, not a stall."""


@dataclass
class _Request:
    future: asyncio.Future[tuple[np.ndarray, float]]
    task: str
    obs_step: int
    tick: int
    available_at: int
    """Simulated mode: the tick at which the (already computed) chunk may enter the queue."""


class ChunkScheduler:
    """Composes with any `hime.protocols.Policy` (like openpi-client's ActionChunkBroker).

    `chunk_size` is H (a longer chunk from the policy is truncated, a shorter one used as is) and
    `execute_steps` K. `control_hz` converts measured latency into ticks for the prefetch lead.
    `clock`, given in simulated mode, is charged the modelled latency when the loop really has to
    wait (no prefetch, or `sim_latency_steps` too long for the chunk), so a stall costs virtual time.
    """

    def __init__(self, policy: Policy, *, chunk_size: int = 10, execute_steps: int = 5,
                 prefetch: bool = True, blend: Blend = "latest", simulated: bool = False,
                 on_chunk: Callable[[ChunkStats], None] | None = None, control_hz: float = 10.0,
                 sim_latency_steps: int = 0, clock: ChargeClock | None = None,
                 action_dim: int = ACTION_DIM) -> None:
        if chunk_size < 1 or not 1 <= execute_steps <= chunk_size:
            raise ValueError(f"need 1 <= execute_steps ({execute_steps}) <= chunk_size ({chunk_size})")
        if blend not in ("latest", "weighted_average"):
            raise ValueError(f"blend must be 'latest' or 'weighted_average', not {blend!r}")
        if control_hz <= 0 or sim_latency_steps < 0:
            raise ValueError("control_hz must be > 0 and sim_latency_steps >= 0")
        self.policy = policy
        self.chunk_size = chunk_size
        self.execute_steps = execute_steps
        self.prefetch = prefetch
        self.blend: Blend = blend
        self.simulated = simulated
        self.on_chunk = on_chunk
        self.control_hz = control_hz
        self.sim_latency_steps = sim_latency_steps
        self.clock = clock
        self.action_dim = action_dim
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hime-policy")
        self._latencies: deque[float] = deque(maxlen=_LATENCY_WINDOW)
        self._closed = False
        self._stalls = 0
        self._stall_s = 0.0
        self._cold_starts = 0
        self._chunks = 0
        self._errors = 0
        self._clear()

    # --- public surface ----------------------------------------------------------------------

    @property
    def stalls(self) -> int:
        """Ticks at which `next_action` had to wait for inference (start-ups after a reset excluded)."""
        return self._stalls

    @property
    def stall_s(self) -> float:
        """Total time those waits took (wall seconds; modelled seconds in simulated mode)."""
        return self._stall_s

    @property
    def cold_starts(self) -> int:
        """Waits for the first chunk after a reset, which no scheduling can avoid."""
        return self._cold_starts

    @property
    def chunks(self) -> int:
        return self._chunks

    @property
    def errors(self) -> int:
        """Failed inferences survived on queued actions (retried on the next tick)."""
        return self._errors

    @property
    def queue_len(self) -> int:
        return len(self._queue)

    @property
    def lead_ticks(self) -> int:
        """How many ticks before the open-loop window ends the next inference starts."""
        if self.simulated:
            return self.sim_latency_steps
        if not self._latencies:
            return self.execute_steps  # nothing measured yet: start as early as the chunk allows
        return math.ceil(max(self._latencies) * self.control_hz) + 1

    async def next_action(self, obs: Observation, task: str) -> np.ndarray:
        """The action for this control tick; waits only when no queued action is left."""
        if self._closed:
            raise PolicyError("ChunkScheduler is closed")
        if self._task is not None and task != self._task:
            log.info("task changed without reset (%r -> %r): resetting the chunk queue", self._task, task)
            self.reset()
        self._task = task
        if self._inflight is not None and self._ready(self._inflight):
            await self._collect(self._inflight, waited_s=0.0)
        while not self._queue:
            await self._wait_for_chunk(obs, task)
        assert self._boundary is not None  # set by every merge that filled the queue
        if self.prefetch and self._inflight is None and self._boundary - self._tick <= self.lead_ticks:
            await self._start(obs, task)
        action = self._queue.popleft()
        self._tick += 1
        return action

    def reset(self) -> None:
        """New subtask or episode: drop queued actions and any in-flight chunk, reset the policy.

        The worker thread cannot be interrupted: an inference already running finishes and its
        result is discarded. `policy.reset()` is queued on the same worker so it never runs
        concurrently with `infer`.
        """
        if self._inflight is not None:
            self._discard(self._inflight)
        self._clear()
        if not self._closed:
            self._pool.submit(self._reset_policy)

    async def aclose(self) -> None:
        """Discard pending work and wait (off the loop) for a running inference to finish."""
        if self._closed:
            return
        if self._inflight is not None:
            self._discard(self._inflight)
        self._clear()
        self._closed = True
        await asyncio.to_thread(self._pool.shutdown, wait=True, cancel_futures=True)

    # --- internals -----------------------------------------------------------------------------

    def _clear(self) -> None:
        self._queue: deque[np.ndarray] = deque()
        self._tick = 0
        self._boundary: int | None = None  # tick at which the current chunk's open-loop window ends
        self._inflight: _Request | None = None
        self._task: str | None = None

    def _ready(self, req: _Request) -> bool:
        if self.simulated:
            return req.available_at <= self._tick
        return req.future.done()

    async def _start(self, obs: Observation, task: str, *, deliver: bool = True) -> _Request:
        loop = asyncio.get_running_loop()
        future = loop.run_in_executor(self._pool, self._infer, obs, task)
        req = _Request(future, task, obs.step, self._tick, self._tick + self.sim_latency_steps)
        self._inflight = req
        if self.simulated:
            # No overlap on the virtual clock: compute now (time stands still), deliver later.
            await asyncio.wait({future})  # a failure surfaces in _collect, as on the wall clock
            if deliver and self._ready(req):
                await self._collect(req, waited_s=0.0)
        return req

    async def _wait_for_chunk(self, obs: Observation, task: str) -> None:
        """The queue is empty: wait for the in-flight chunk, starting one if there is none."""
        cold = self._boundary is None
        req = self._inflight or await self._start(obs, task, deliver=False)
        t0 = time.perf_counter()
        if self.simulated:
            waited = max(0, req.available_at - self._tick) / self.control_hz
            if self.clock is not None and waited > 0:
                await self.clock.charge(waited)
        else:
            await asyncio.wait({req.future})  # never cancels it; a failure surfaces in _collect
            waited = time.perf_counter() - t0
        if cold:
            self._cold_starts += 1
        elif waited > 0 or not self.simulated:  # simulated with no modelled latency: nothing waited
            self._stalls += 1
            self._stall_s += waited
        await self._collect(req, waited_s=waited, cold=cold, must=True)

    async def _collect(self, req: _Request, *, waited_s: float, cold: bool = False,
                       must: bool = False) -> None:
        """Merge an arrived chunk into the queue (or count its failure)."""
        self._inflight = None
        try:
            chunk, latency = await req.future
        except PolicyError as e:
            self._errors += 1
            if must:
                raise
            log.warning("policy inference failed, running on %d queued actions: %s", len(self._queue), e)
            return
        self._latencies.append(latency)
        self._chunks += 1
        elapsed = self._tick - req.tick
        horizon = min(len(chunk), self.chunk_size)
        if not self.prefetch:
            horizon = min(horizon, self.execute_steps)  # the rest would never run
        new = chunk[elapsed:horizon].copy()
        old = np.array(self._queue) if self._queue else np.empty((0, self.action_dim))
        blended = 0
        if self.blend == "weighted_average" and len(old) and len(new):
            blended = min(len(old), len(new))
            new[:blended] = OLD_WEIGHT * old[:blended] + (1.0 - OLD_WEIGHT) * new[:blended]
        if len(new):
            self._queue = deque(new)
            # the open-loop window counts from arrival: K actions of each chunk run before the next
            self._boundary = self._tick + min(self.execute_steps, len(new))
        # else: entirely stale (only after a long stall); keep the old queue, the next tick re-asks
        stats = ChunkStats(task=req.task, obs_step=req.obs_step, tick_requested=req.tick,
                           tick_arrived=self._tick, latency_s=latency, queue_len=len(old),
                           dropped=min(elapsed, horizon), queued=len(new), blended=blended,
                           waited_s=waited_s, cold=cold)
        if self.on_chunk is not None:
            try:
                self.on_chunk(stats)
            except Exception:  # a trace writer's bug must not stop the arm
                log.exception("on_chunk callback failed")

    def _discard(self, req: _Request) -> None:
        req.future.cancel()  # if already running, the thread finishes and the result is dropped

    def _infer(self, obs: Observation, task: str) -> tuple[np.ndarray, float]:
        """Worker thread: run the policy and validate what it returns."""
        t0 = time.perf_counter()
        try:
            raw = self.policy.infer(obs, task)
        except PolicyError:
            raise
        except HimeError as e:
            raise PolicyError(str(e)) from e
        except Exception as e:
            raise PolicyError(f"{type(self.policy).__name__}.infer failed: {e!r}") from e
        latency = time.perf_counter() - t0
        return validate_chunk(raw, self.action_dim), latency

    def _reset_policy(self) -> None:
        try:
            self.policy.reset()
        except Exception:
            log.exception("%s.reset failed", type(self.policy).__name__)


def validate_chunk(raw: object, action_dim: int = ACTION_DIM) -> np.ndarray:
    """An (H, action_dim) finite float array, or PolicyError naming what is wrong."""
    try:
        chunk = np.asarray(raw, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise PolicyError(f"policy returned a non-numeric chunk: {e}") from e
    if chunk.ndim != 2 or chunk.shape[0] < 1 or chunk.shape[1] != action_dim:
        raise PolicyError(f"policy returned a chunk of shape {chunk.shape}, expected (H, {action_dim})")
    if not np.isfinite(chunk).all():
        raise PolicyError("policy returned a chunk with NaN or inf")
    return chunk
