"""The Planner role (episodic memory): one invocation of the paper's two-turn protocol.

Turn 1 asks the large VLM which memory to QUERY; the runtime runs the queries and shows the
records (with their images) in turn 2, where the model writes CREATE/UPDATE/DELETE operations and
the plan. The baselines (transient, flat memory, the oracle) are other `planner_kind`s of the same
role, chosen by configuration. What this module guarantees whatever the model writes:

- a reply that is not the protocol is re-asked once with the error, then the old plan is kept;
- an empty or unusable reply never marks the task done;
- operations are validated as a batch: invalid ones are rejected and traced, the valid ones are
  applied together (all or nothing) in a worker thread, never on the event loop.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hime.config import AgentConfig, LatencyModel
from hime.errors import HimeError, ProtocolError, VLMError
from hime.memory.procedural import ProceduralMemory
from hime.memory.working import WorkingMemory
from hime.protocols import Clock, MemoryStore, VLMClient
from hime.schema import ChatResult, MemoryRecord, PlanList, PlannerReply
from hime.trace import Trace
from hime.vlm import prompts
from hime.vlm.protocol import parse_flat_reply, parse_planner_reply, parse_transient_reply

log = logging.getLogger(__name__)

Parser = Callable[[str], PlannerReply]


@dataclass
class PlannerStats:
    requests: int = 0
    invocations: int = 0
    failures: int = 0
    consecutive_failures: int = 0
    overhead_s: list[float] = field(default_factory=list)
    """Runtime time per invocation excluding model time: encoding, retrieval, parsing, applying."""


@dataclass
class Planner:
    config: AgentConfig
    client: VLMClient | None
    clock: Clock
    trace: Trace
    procedural: ProceduralMemory
    working: WorkingMemory
    task: prompts.TaskPrompt
    memory: MemoryStore | None = None
    oracle: Callable[[], str | None] | None = None
    on_subtask: Callable[[int, str | None], None] | None = None
    """Told of every new current subtask (index, text): the simulator marks when it began."""
    stats: PlannerStats = field(default_factory=PlannerStats)
    keyframes: list[Any] = field(default_factory=list)
    """Flat-memory baseline: the FIFO of keyframes the model selected (Frames)."""
    _turn: int = 0

    # ---------------------------------------------------------------------------------------
    async def invoke(self, reason: str, step: int) -> bool:
        """One Planner invocation; True when the plan was updated from a valid reply."""
        self.stats.invocations += 1
        self._turn += 1
        started = time.perf_counter()
        model_s = 0.0
        self.trace.event("planner_invocation", step, reason=reason, turn=self._turn)
        try:
            kind = self.config.planner_kind
            if kind == "oracle":
                ok = self._oracle(step)
            elif kind == "hime" and self.config.uses_contextual_memory:
                ok, model_s = await self._two_turn(step)
            elif kind == "transient":
                ok, model_s = await self._single(step, "transient")
            elif kind == "flat":
                ok, model_s = await self._single(step, "flat")
            else:
                ok, model_s = await self._single(step, "plan")
        except VLMError as exc:
            self.trace.fault("planner_endpoint", step, str(exc))
            log.warning("planner request failed, keeping the old plan: %s", exc)
            ok = False
        overhead = time.perf_counter() - started - model_s
        self.stats.overhead_s.append(max(0.0, overhead))
        if ok:
            self.stats.consecutive_failures = 0
        else:
            self.stats.failures += 1
            self.stats.consecutive_failures += 1
        return ok

    # ---------------------------------------------------------------------------------------
    async def _chat(self, messages: list[dict[str, Any]], step: int, turn: str) -> tuple[ChatResult, float]:
        assert self.client is not None
        try:
            result = await self.client.chat(messages, max_tokens=self.config.planner.max_tokens, role="planner")
        except VLMError as exc:
            self.stats.requests += exc.attempts or 1  # failed requests are API calls too
            raise
        wall = result.latency_s  # the model's time on the wire; encoding and the rest are ours
        self.stats.requests += result.attempts
        await self.clock.charge(_latency(self.config.planner_latency, result))
        self.trace.event("planner_request", step, turn=turn, latency_s=round(result.latency_s, 4),
                         prompt_tokens=result.prompt_tokens, completion_tokens=result.completion_tokens,
                         images=result.images, attempts=result.attempts, model=result.model)
        return result, wall

    async def _ask(self, messages: list[dict[str, Any]], parse: Parser, step: int,
                   turn: str) -> tuple[PlannerReply | None, list[dict[str, Any]], float]:
        """Ask, parse, and on a ProtocolError re-ask (bounded) with the error quoted."""
        model_s = 0.0
        for attempt in range(self.config.reask_on_error + 1):
            result, wall = await self._chat(messages, step, turn)
            model_s += wall
            try:
                reply = parse(result.text)
            except ProtocolError as exc:
                self.trace.fault("planner_protocol", step, f"turn {turn}: {exc}")
                if attempt < self.config.reask_on_error:
                    messages = [*messages, {"role": "assistant", "content": result.text},
                                prompts.retry_message(str(exc))]
                continue
            return reply, [*messages, {"role": "assistant", "content": result.text}], model_s
        return None, messages, model_s

    # ---------------------------------------------------------------------------------------
    async def _two_turn(self, step: int) -> tuple[bool, float]:
        assert self.memory is not None
        frames = self.working.sample(self.config.planner_frame_mode, self.config.planner_frames)
        images = [f.image for f in frames]
        user = self.procedural.take_unread()
        size = await asyncio.to_thread(len, self.memory)
        turn1 = prompts.planner_turn1_messages(self.task, self.procedural.plan, self._all_user(), images,
                                               step=step, t=self.clock.now(), memory_size=size)
        reply1, convo, model1 = await self._ask(turn1, parse_planner_reply, step, "1")
        if reply1 is None:
            self._requeue(user)
            return False, model1
        queries = [op.query for op in reply1.operations if op.type == "QUERY" and op.query]
        stray = [op.type for op in reply1.operations if op.type != "QUERY"]
        self.trace.event("planner_turn", step, turn=1, queries=queries, ignored_ops=stray,
                         summary=reply1.summary[:500])
        results, record_images = await asyncio.to_thread(self._run_queries, queries)
        turn2 = prompts.planner_turn2_messages(convo[:-1], convo[-1]["content"], results, record_images,
                                               modality=self.config.modality)
        reply2, _, model2 = await self._ask(turn2, _needs_plan(parse_planner_reply), step, "2")
        if reply2 is None:
            self._requeue(user)
            return False, model1 + model2
        await self._apply(reply2, images, frames, step)
        self._set_plan(reply2.plan, step, "planner")
        self.trace.event("planner_turn", step, turn=2, plan=reply2.plan.render() if reply2.plan else "",
                         summary=reply2.summary[:500])
        return True, model1 + model2

    def _run_queries(self, queries: Sequence[str]) -> tuple[list[tuple[str, list[MemoryRecord]]],
                                                             dict[int, np.ndarray]]:
        """Run turn 1's queries (in a worker thread): each query's records, deduplicated across queries."""
        from hime.memory.policies import present

        assert self.memory is not None
        seen: set[int] = set()
        results: list[tuple[str, list[MemoryRecord]]] = []
        images: dict[int, np.ndarray] = {}
        for q in queries:
            found = [r for r in self.memory.query(q, k=self.config.query_k) if r.id not in seen]
            seen.update(r.id for r in found)
            shown = [present(r, self.config.modality) for r in found]
            results.append((q, shown))
            if self.config.modality != "text_only":
                for r in shown:
                    img = self.memory.load_image(r) if r.image else None  # type: ignore[attr-defined]
                    if img is not None:
                        images[r.id] = img
        return results, images

    async def _apply(self, reply: PlannerReply, images: list[np.ndarray], frames: list[Any], step: int) -> None:
        assert self.memory is not None
        writes = [op for op in reply.operations if op.type != "QUERY"]
        if not writes:
            return
        store: Any = self.memory
        valid, rejected = store.validate(writes, n_images=len(images))
        for op, why in rejected:
            self.trace.event("memory_op_rejected", step, op=op.type, id=op.id, reason=why)
        if not valid:
            return
        try:
            changed = await asyncio.to_thread(store.apply, valid, images=images, step=step, turn=self._turn)
        except HimeError as exc:
            self.trace.fault("memory_apply", step, f"batch of {len(valid)} not applied: {exc}")
            return
        created = iter(getattr(changed, "created", []))
        for op in valid:
            rid = next(created, None) if op.type == "CREATE" else op.id
            record = store.get(rid) if rid is not None and op.type != "DELETE" else None
            self.trace.event("memory_op", step, op=op.type, id=rid, tags=op.tags, text=op.text,
                             image_index=op.image_index,
                             image_step=frames[op.image_index - 1].step if op.image_index else None,
                             image=self._relative(record.image) if record is not None and op.image_index else None)
        for rid in getattr(changed, "evicted", []):
            self.trace.event("memory_op", step, op="EVICT", id=rid)
        self.trace.event("memory_changed", step, ids=sorted(int(i) for i in changed), size=len(store))

    # ---------------------------------------------------------------------------------------
    async def _single(self, step: int, kind: str) -> tuple[bool, float]:
        """One-turn planners: the plan-only prompt, the transient and the flat-memory baselines."""
        user = self.procedural.take_unread()  # consumed now; handed back if the turn fails
        everything = self._all_user()
        if kind == "transient":
            last = self.working.latest()
            if last is None:
                self._requeue(user)
                return False, 0.0
            msgs = prompts.transient_messages(self.task, self.procedural.current_text, everything, last.image)
            parse: Parser = parse_transient_reply
        elif kind == "flat":
            recent = self.working.window(self.config.planner_frames)
            msgs = prompts.flat_messages(self.task, self.procedural.plan, everything,
                                         [f.image for f in recent], [f.image for f in self.keyframes])
            parse = parse_flat_reply
        else:
            frames = self.working.sample(self.config.planner_frame_mode, self.config.planner_frames)
            msgs = prompts.planner_single_messages(self.task, self.procedural.plan, everything,
                                                   [f.image for f in frames], step=step, t=self.clock.now())
            parse = _needs_plan(parse_planner_reply)
        reply, _, model_s = await self._ask(msgs, parse, step, kind)
        if reply is None or reply.plan is None:
            self._requeue(user)
            return False, model_s
        if kind == "flat":
            self._keep_keyframes(reply.keyframes, recent, step)
        if kind in ("transient", "flat"):
            plan = reply.plan
            self._advance(plan.current.text if plan.current else None, plan.is_complete, step, kind)
        else:
            self._set_plan(reply.plan, step, "planner")
        self.trace.event("planner_turn", step, turn=1, kind=kind, plan=self.procedural.plan.render())
        return True, model_s

    def _keep_keyframes(self, nominated: list[int], recent: list[Any], step: int) -> None:
        """MemER-like: nominations (1-based into the recent frames) clustered, one per cluster, FIFO of N."""
        from hime.eval.flat_keyframes import cluster_keyframes

        steps = [recent[i - 1].step for i in nominated if 1 <= i <= len(recent)]
        chosen = set(cluster_keyframes(steps, merge_distance=self.config.flat_merge_distance))
        have = {f.step for f in self.keyframes}
        for frame in recent:
            if frame.step in chosen and frame.step not in have:
                self.keyframes.append(frame)
        self.keyframes.sort(key=lambda f: f.step)
        del self.keyframes[: max(0, len(self.keyframes) - self.config.flat_keyframes)]
        self.trace.event("keyframes", step, steps=[f.step for f in self.keyframes])

    def _oracle(self, step: int) -> bool:
        """The paper's human high-level: the ground-truth next subtask from the simulator."""
        if self.oracle is None:
            raise HimeError("the oracle method needs a simulator that knows the ground truth")
        nxt = self.oracle()
        self._advance(nxt, nxt is None, step, "oracle")
        self.trace.event("planner_turn", step, turn=1, kind="oracle", plan=self.procedural.plan.render())
        return True

    # ---------------------------------------------------------------------------------------
    def _set_plan(self, plan: PlanList | None, step: int, source: str) -> None:
        if plan is None:
            return
        changed = self.procedural.set_plan(plan, step=step, source=source)
        if changed:
            self._subtask_changed(step)

    def _advance(self, subtask: str | None, complete: bool, step: int, source: str) -> None:
        if self.procedural.advance_to(subtask, complete, step=step, source=source):
            self._subtask_changed(step)

    def _subtask_changed(self, step: int) -> None:
        self.working.start_subtask(self.procedural.subtask_index)
        if self.on_subtask is not None:
            self.on_subtask(self.procedural.subtask_index, self.procedural.current_text)
        self.trace.event("subtask", step, index=self.procedural.subtask_index,
                         text=self.procedural.current_text, complete=self.procedural.plan.is_complete)

    def _relative(self, path: str | None) -> str | None:
        """Image paths in the trace are relative to the run directory, so a run dir can be moved."""
        if path is None or self.trace.run_dir is None:
            return path
        try:
            return str(Path(path).resolve().relative_to(self.trace.run_dir.resolve()))
        except ValueError:
            return path

    def _all_user(self) -> list[str]:
        """Every user message so far: a Planner turn may need what was said at the start."""
        return list(self.procedural.user_messages)

    def _requeue(self, user: list[str]) -> None:
        self.procedural.unread += len(user)


def _latency(model: LatencyModel, result: ChatResult) -> float:
    return model.seconds(result.prompt_tokens, result.completion_tokens, result.images)


def _needs_plan(parse: Parser) -> Parser:
    def parse_with_plan(text: str) -> PlannerReply:
        reply = parse(text)
        if reply.plan is None:
            raise ProtocolError("the final turn must give a non-empty <plan_list>")
        return reply

    return parse_with_plan
