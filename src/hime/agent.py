"""The HiMe runtime: three coroutines at their own rates under one TaskGroup.

- the Executor ticks at `control_hz` on absolute deadlines and drives the robot with the policy;
- the Sentry wakes every `sentry_every` steps and asks whether the current subtask is done;
- the Planner waits for a trigger (start, Sentry `done`, a user message, the fixed-interval
  fallback or, for methods without a Sentry, a periodic timer) and runs one invocation.

They share state only through the memory objects and `Signal`s. Whatever ends the episode (plan
complete, max steps, a fault, Ctrl-C) the robot is put in its safe state and the run directory
is closed with a summary.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from hime.clock import SimClock, WallClock
from hime.config import AgentConfig
from hime.errors import HimeError, PolicyError, RobotError
from hime.executor import Executor
from hime.memory.procedural import ProceduralMemory
from hime.memory.working import WorkingMemory
from hime.planner import Planner
from hime.policies.chunking import ChunkScheduler
from hime.protocols import MemoryStore, Policy, Robot, VLMClient
from hime.schema import EpisodeSummary, MemoryRecord, Observation, PlanList, Terminated
from hime.sentry import Sentry
from hime.trace import Trace
from hime.vlm.prompts import TaskPrompt

log = logging.getLogger(__name__)

TICK_STATS_EVERY = 50
NO_PLAN_ATTEMPTS = 3
NO_PLAN_BACKOFF_S = 1.0
POLICY_FAILURES_MAX = 20


class EpisodeHooks(Protocol):
    """What an environment that knows the ground truth (the simulator) adds to an episode.

    A real robot has none of these; `NoHooks` is used. They never reach the models: they feed
    the human events, the metrics and the oracle baseline.
    """

    def on_step(self, step: int) -> list[str]: ...
    def progress(self) -> tuple[int, int]: ...
    def oracle_next(self) -> str | None: ...
    def facts_needed(self) -> list[set[str]] | None: ...
    def subtask_done(self, text: str) -> bool | None: ...
    def on_subtask(self, index: int, text: str | None) -> None: ...


class NoHooks:
    def on_step(self, step: int) -> list[str]:
        return []

    def progress(self) -> tuple[int, int]:
        return (0, 0)

    def oracle_next(self) -> str | None:
        return None

    def facts_needed(self) -> list[set[str]] | None:
        return None

    def subtask_done(self, text: str) -> bool | None:
        return None

    def on_subtask(self, index: int, text: str | None) -> None:
        pass


def _complete_hooks(hooks: Any) -> EpisodeHooks:
    """Fill in the hooks an environment does not provide with NoHooks' answers."""
    missing = [n for n in ("on_step", "progress", "oracle_next", "facts_needed", "subtask_done", "on_subtask")
               if not callable(getattr(hooks, n, None))]
    if not missing:
        return hooks  # type: ignore[no-any-return]
    null = NoHooks()

    class _Filled:
        def __getattr__(self, name: str) -> Any:
            return getattr(null, name) if name in missing else getattr(hooks, name)

    return _Filled()  # type: ignore[return-value]


class _EpisodeOver(Exception):
    def __init__(self, reason: Terminated) -> None:
        super().__init__(reason)
        self.reason: Terminated = reason


_TRIGGER_PRIORITY = {"user": 4, "start": 3, "sentry": 2, "fallback": 1, "periodic": 0}


def fact_hit(facts: list[set[str]], records: list[MemoryRecord]) -> bool:
    """Every needed fact is held by some current (not past) record's tags and text."""
    current = [(" ".join(r.tags) + " " + r.text).lower().replace("_", " ") for r in records if not r.is_past]
    return all(any(all(k.lower() in blob for k in fact) for blob in current) for fact in facts)


@dataclass
class Agent:
    """One episode of HiMe. Build it with the parts you have; `await agent.run()` runs it.

    `memory` is the contextual memory store (None for methods that keep none); `hooks` connects a
    simulator's ground truth; `clock` is a `SimClock` for the simulator, a `WallClock` otherwise.
    The agent owns the episode's robot session: it connects the robot and always leaves it safe.
    """

    config: AgentConfig
    robot: Robot
    policy: Policy
    task: TaskPrompt
    planner_client: VLMClient | None
    sentry_client: VLMClient | None = None
    memory: MemoryStore | None = None
    clock: SimClock | WallClock = field(default_factory=WallClock)
    run_dir: Path | None = None
    hooks: EpisodeHooks = field(default_factory=NoHooks)
    task_name: str = "custom"
    seed: int = 0
    on_update: Callable[[Agent], None] | None = None
    """Called after each tick and Planner turn (the live terminal view uses it); must be cheap."""
    start_step: int = 0
    start_plan: PlanList | None = None
    tick_listeners: list[Callable[[Observation, np.ndarray, str], None]] = field(default_factory=list)
    """Called after each tick that acted, with (observation, action, subtask): e.g. a recorder.
    Called on the loop, so a listener must not block (hime.record.BackgroundRecorder queues)."""

    def __post_init__(self) -> None:
        cfg = self.config
        self.hooks = _complete_hooks(self.hooks)
        self.trace = Trace(self.run_dir, clock_now=self.clock.now)
        self.procedural = ProceduralMemory(instruction=self.task.instruction)
        if self.start_plan is not None:
            self.procedural.set_plan(self.start_plan, step=self.start_step, source="resume")
        self.working = WorkingMemory(window=cfg.sentry_window, keep=4 * cfg.planner_frames)
        self.scheduler = ChunkScheduler(self.policy, chunk_size=cfg.chunk_size, execute_steps=cfg.execute_steps,
                                        prefetch=cfg.prefetch, blend=cfg.blend, simulated=self.clock.simulated,
                                        control_hz=cfg.control_hz,
                                        on_chunk=self._on_chunk)
        self.executor = Executor(self.robot, self.scheduler, self.clock, self.trace, self.working,
                                 period=1.0 / cfg.control_hz, step=self.start_step)
        self.planner = Planner(cfg, self.planner_client, self.clock, self.trace, self.procedural, self.working,
                               self.task, memory=self.memory if cfg.uses_contextual_memory else None,
                               oracle=self.hooks.oracle_next, on_subtask=self.hooks.on_subtask)
        self.sentry = (Sentry(cfg, self.sentry_client or self.planner_client, self.clock, self.trace,  # type: ignore[arg-type]
                              self.working, self.task.sentry_criteria, truth=self.hooks.subtask_done)
                       if cfg.sentry_enabled else None)
        self._sentry_tick = self.clock.signal()
        self._trigger = self.clock.signal()
        self._plan_ready = self.clock.signal()
        self._reason: str | None = None
        self._busy = False
        self._hold = False
        self._last_planner_step = self.start_step
        self.memory_checks: list[bool] = []
        self.terminated: Terminated | None = None
        self._wall0 = 0.0

    # --- public -------------------------------------------------------------------------------
    @property
    def step(self) -> int:
        return self.executor.step

    @property
    def plan(self) -> PlanList:
        return self.procedural.plan

    def tell(self, text: str) -> None:
        """A user message mid-episode: it reaches the Planner's next prompt and triggers it now."""
        text = text.strip()
        if not text:
            return
        self.procedural.tell(text)
        self.trace.event("user_message", self.step, text=text)
        self._trigger_planner("user")

    async def run(self) -> EpisodeSummary:
        self._wall0 = time.perf_counter()
        self.trace.event("episode_start", self.step, task=self.task_name, method=self.config.method,
                         seed=self.seed, config=self.config.model_dump(mode="json", exclude={"planner", "sentry"}))
        reason: Terminated = "fault"
        try:
            await asyncio.to_thread(self.robot.connect)
            await self.executor.prime(self.procedural.subtask_index)
            if self.procedural.plan.current is None:
                self._trigger_planner("start")
            reason = await self._run_loops()
        except asyncio.CancelledError:
            reason = "interrupted"
        except RobotError as exc:
            self.trace.fault("robot", self.step, str(exc))
            reason = "fault"
        finally:
            self.terminated = reason
            progress = await asyncio.to_thread(self._safe_progress)  # read the world before it closes
            await self._shutdown()
        return self._finish(reason, progress)

    # --- loops ------------------------------------------------------------------------------------
    async def _run_loops(self) -> Terminated:
        outcome: list[Terminated] = []
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._executor_loop(), name="hime-executor")
                tg.create_task(self._planner_loop(), name="hime-planner")
                if self.sentry is not None:
                    tg.create_task(self._sentry_loop(), name="hime-sentry")
        except* _EpisodeOver as group:
            outcome.append(group.exceptions[0].reason)  # type: ignore[attr-defined]
        except* RobotError as group:
            err = group.exceptions[0]
            self.trace.fault("robot", self.step, str(err))
            log.error("robot fault, stopping: %s", err)
            outcome.append("fault")
        return outcome[0] if outcome else "fault"

    async def _executor_loop(self) -> None:
        cfg = self.config
        last_index = -1
        policy_failures = 0
        with self.clock.actor():
            while True:
                if self.procedural.plan.is_complete:
                    raise _EpisodeOver("plan_complete")
                if self.step >= cfg.max_steps:
                    raise _EpisodeOver("max_steps")
                task = self.procedural.current_text
                if self._busy and (self._hold or task is None):
                    await self._plan_ready.wait()
                    self.executor.rearm()
                    continue
                await self.executor.wait_deadline()
                if self.procedural.subtask_index != last_index:
                    self.scheduler.reset()  # a new subtask, even when its text repeats the last one
                    last_index = self.procedural.subtask_index
                try:
                    await self.executor.tick(task, self.procedural.subtask_index)
                except PolicyError as exc:
                    # the arm keeps its last command; a policy that keeps failing ends the episode
                    self.trace.fault("policy", self.step, str(exc))
                    policy_failures += 1
                    if policy_failures >= POLICY_FAILURES_MAX:
                        raise _EpisodeOver("fault") from exc
                    continue
                policy_failures = 0
                self._after_tick(task)

    def _after_tick(self, task: str | None) -> None:
        cfg, step = self.config, self.step
        obs, action = self.executor.last_obs, self.executor.last_action
        if task is not None and action is not None and obs is not None:
            for listener in self.tick_listeners:
                listener(obs, action, task)
        for text in self.hooks.on_step(step):
            self.tell(text)
        since = step - self._last_planner_step
        if self.sentry is not None and task is not None and step % cfg.sentry_every == 0 and not self._busy:
            self._sentry_tick.set()
        if cfg.periodic_every is not None and since >= cfg.periodic_every:
            self._trigger_planner("periodic")
        elif self.sentry is not None and cfg.fallback_every is not None and since >= cfg.fallback_every:
            self._trigger_planner("fallback")
        if step % TICK_STATS_EVERY == 0:
            st = self.executor.stats
            done, total = self.hooks.progress()
            self.trace.event("tick_stats", step, lateness_p50_ms=round(st.percentile_ms(50), 3),
                             lateness_p99_ms=round(st.percentile_ms(99), 3), missed=st.missed,
                             stalls=self.scheduler.stalls)
            if total:
                self.trace.event("gt_progress", step, done=done, total=total)
        if self.on_update is not None:
            self.on_update(self)

    def _trigger_planner(self, reason: str) -> None:
        if self._reason is None or _TRIGGER_PRIORITY.get(reason, 0) > _TRIGGER_PRIORITY.get(self._reason, 0):
            self._reason = reason
        if not self._busy:
            self._busy = True
            self._plan_ready.clear()
        # hold still after a Sentry `done`, a user message or at the start; keep going on timers
        hold_now = self.config.pending_policy == "hold" and reason in ("sentry", "user", "start")
        self._hold = self._hold or hold_now
        self._trigger.set()

    async def _planner_loop(self) -> None:
        with self.clock.actor():
            while True:
                await self._trigger.wait()
                self._trigger.clear()
                reason, self._reason = self._reason or "periodic", None
                ok = await self.planner.invoke(reason, self.step)
                self._last_planner_step = self.step
                await self._check_memory()
                self._save_state()
                if self._reason is None:  # no newer trigger arrived meanwhile
                    self._busy = False
                    self._hold = False
                    self._plan_ready.set()
                if self.on_update is not None:
                    self.on_update(self)
                if not ok and self.procedural.plan.current is None:
                    # nothing to execute: retry with a bounded backoff, then give up with a fault
                    if self.planner.stats.consecutive_failures >= NO_PLAN_ATTEMPTS:
                        self.trace.fault("no_plan", self.step,
                                         f"the Planner gave no usable plan {NO_PLAN_ATTEMPTS} times in a row")
                        raise _EpisodeOver("fault")
                    self._trigger_planner("start")
                    await self.clock.sleep(NO_PLAN_BACKOFF_S * self.planner.stats.consecutive_failures)

    async def _sentry_loop(self) -> None:
        assert self.sentry is not None
        with self.clock.actor():
            while True:
                await self._sentry_tick.wait()
                self._sentry_tick.clear()
                task, index = self.procedural.current_text, self.procedural.subtask_index
                if task is None or self._busy:
                    continue
                done = await self.sentry.check(task, self.step)
                if done and index == self.procedural.subtask_index and not self._busy:
                    self._trigger_planner("sentry")

    # --- bookkeeping -----------------------------------------------------------------------------
    def _on_chunk(self, stats: Any) -> None:
        fields = stats.model_dump() if hasattr(stats, "model_dump") else dict(vars(stats))
        self.trace.event("chunk", self.step, **fields)

    async def _check_memory(self) -> None:
        """memory_hit_rate: after an invocation, does memory hold what the next subtask needs?"""
        if self.memory is None or not self.config.uses_contextual_memory:
            return
        needed = self.hooks.facts_needed()
        if not needed:
            return
        from hime.memory.policies import present

        records = await asyncio.to_thread(self.memory.records)
        shown = [present(r, self.config.modality) for r in records]
        hit = fact_hit(needed, shown)
        self.memory_checks.append(hit)
        self.trace.event("memory_check", self.step, needed=[sorted(f) for f in needed], hit=hit)

    def _save_state(self) -> None:
        """What `--resume` needs besides the memory store: the plan, the step, the user messages."""
        self.trace.write_json("state.json", {
            "step": self.step, "plan": self.procedural.plan.model_dump(mode="json"),
            "user_messages": self.procedural.user_messages, "task": self.task_name,
            "method": self.config.method, "seed": self.seed,
        })

    async def _shutdown(self) -> None:
        try:
            await asyncio.to_thread(self.robot.safe)
        except Exception as exc:  # the arm must be left safe; report, never mask the episode's end
            log.error("robot.safe() failed: %s", exc)
            self.trace.fault("safe", self.step, str(exc))
        try:
            await self.scheduler.aclose()
        finally:
            try:
                await asyncio.to_thread(self.robot.disconnect)
            except Exception as exc:
                log.error("robot.disconnect() failed: %s", exc)

    def _safe_progress(self) -> tuple[int, int]:
        try:
            return self.hooks.progress()
        except Exception as exc:  # a broken ground truth must not lose the episode's data
            log.error("progress() failed: %s", exc)
            self.trace.fault("progress", self.step, str(exc))
            return (0, 0)

    def _finish(self, reason: Terminated, progress: tuple[int, int]) -> EpisodeSummary:
        done, total = progress
        memory_size = len(self.memory) if (self.memory is not None and self.config.uses_contextual_memory) else 0
        st = self.executor.stats
        summary = EpisodeSummary(
            task=self.task_name, method=self.config.method, seed=self.seed, steps=self.step,
            subtasks_total=total, subtasks_done=done, task_progress=(done / total) if total else 0.0,
            planner_requests=self.planner.stats.requests, planner_invocations=self.planner.stats.invocations,
            api_calls_per_subtask=(self.planner.stats.requests / total) if total else 0.0,
            sentry_requests=self.sentry.stats.requests if self.sentry else 0,
            memory_hit_rate=(sum(self.memory_checks) / len(self.memory_checks)) if self.memory_checks else None,
            memory_size=memory_size, wall_s=round(time.perf_counter() - self._wall0, 3),
            control_lateness_p50_ms=round(st.percentile_ms(50), 3),
            control_lateness_p99_ms=round(st.percentile_ms(99), 3),
            control_missed_ticks=st.missed, terminated=reason, faults=dict(self.trace.faults),
        )
        self._save_state()
        self.trace.event("episode_end", self.step, **summary.model_dump(mode="json"))
        self.trace.write_summary(summary)
        self.trace.close()
        return summary


__all__ = ["Agent", "EpisodeHooks", "HimeError", "NoHooks", "fact_hit"]
