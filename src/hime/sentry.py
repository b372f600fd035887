"""The Sentry role (working memory): is the current subtask done?

A small VLM sees the last `sentry_window` composite frames and only the current subtask's text (the
prototype sent the whole plan labelled "SUBTASK", which confused it). `done` wakes the Planner.
A reply it cannot parse counts as not_done and as a fault, so a babbling model never triggers
replanning by accident, and a dead endpoint only costs the fallback trigger's delay.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from hime.config import AgentConfig
from hime.errors import ProtocolError, VLMError
from hime.memory.working import WorkingMemory
from hime.protocols import Clock, VLMClient
from hime.trace import Trace
from hime.vlm import prompts
from hime.vlm.protocol import parse_sentry_reply

log = logging.getLogger(__name__)


@dataclass
class SentryStats:
    requests: int = 0
    done: int = 0
    faults: int = 0
    overhead_s: list[float] = field(default_factory=list)


@dataclass
class Sentry:
    config: AgentConfig
    client: VLMClient
    clock: Clock
    trace: Trace
    working: WorkingMemory
    criteria: str
    truth: Callable[[str], bool | None] | None = None
    """Ground truth for the current subtask (simulator only), traced beside each verdict."""
    stats: SentryStats = field(default_factory=SentryStats)

    async def check(self, subtask: str, step: int) -> bool:
        frames = self.working.window(self.config.sentry_window, current_only=True)
        if not frames:
            return False
        t0 = time.perf_counter()
        msgs = prompts.sentry_messages(subtask, [f.image for f in frames], self.criteria)
        self.trace.event("sentry_request", step, subtask=subtask, frames=[f.step for f in frames])
        try:
            result = await self.client.chat(msgs, max_tokens=self.config.sentry.max_tokens, role="sentry")
        except VLMError as exc:
            self.stats.requests += exc.attempts or 1
            self.stats.faults += 1
            self.trace.fault("sentry_endpoint", step, str(exc))
            log.warning("sentry request failed; counting as not_done: %s", exc)
            return False
        model_s = result.latency_s
        self.stats.requests += result.attempts
        await self.clock.charge(self.config.sentry_latency.seconds(
            result.prompt_tokens, result.completion_tokens, result.images))
        try:
            done = parse_sentry_reply(result.text).done
        except ProtocolError as exc:
            self.stats.faults += 1
            self.trace.fault("sentry_protocol", step, str(exc))
            done = False
        truth = self.truth(subtask) if self.truth is not None else None
        self.stats.done += int(done)
        self.trace.event("sentry_verdict", step, subtask=subtask, done=done, truth=truth,
                         latency_s=round(result.latency_s, 4), completion_tokens=result.completion_tokens)
        self.stats.overhead_s.append(max(0.0, time.perf_counter() - t0 - model_s))
        return done
