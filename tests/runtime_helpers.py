"""Parts for runtime tests: a minimal arm, a constant policy, and a scripted VLM brain.

The arm and policy are the smallest real implementations of the `Robot` and `Policy`
protocols (the runtime under test is what matters here; the simulator and the WidowX driver have
their own suites). The VLM is a real HTTP server on 127.0.0.1 (tests/vlm_helpers.py) whose
*responses* are scripted per role.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hime.schema import Observation
from hime.vlm.prompts import PLANNER_MARKER, SENTRY_MARKER
from vlm_helpers import RecordedRequest, Scripted, chat_completion


class TinyArm:
    """A Robot that renders flat colour frames whose shade encodes the step (so frames differ)."""

    camera_names = ("front", "wrist")

    def __init__(self, *, observe_s: float = 0.0, fail_at: int | None = None) -> None:
        self.q = np.zeros(7)
        self.acts: list[np.ndarray] = []
        self.safe_calls = 0
        self.connected = False
        self.observe_s = observe_s
        self.fail_at = fail_at
        self.threads: set[str] = set()

    def connect(self) -> None:
        self.connected = True

    def observe(self) -> Observation:
        self.threads.add(threading.current_thread().name)
        if self.observe_s:
            time.sleep(self.observe_s)
        shade = len(self.acts) % 250
        img = np.full((32, 32, 3), shade, dtype=np.uint8)
        return Observation(images={"front": img, "wrist": img.copy()}, state=self.q.copy())

    def act(self, action: np.ndarray) -> None:
        from hime.errors import RobotError

        if self.fail_at is not None and len(self.acts) >= self.fail_at:
            raise RobotError("servo 4 stopped answering")
        self.acts.append(np.asarray(action, dtype=float))
        self.q = np.asarray(action, dtype=float)

    def safe(self) -> None:
        self.safe_calls += 1

    def disconnect(self) -> None:
        self.connected = False


class ConstantPolicy:
    def __init__(self) -> None:
        self.tasks: list[str] = []

    def reset(self) -> None:
        pass

    def infer(self, obs: Observation, task: str) -> np.ndarray:
        self.tasks.append(task)
        return np.tile(np.linspace(0, 1, 7), (10, 1))


def role_of(request: RecordedRequest) -> str:
    body = request.json or {}
    messages = body.get("messages", [])
    system = " ".join(m["content"] for m in messages if m.get("role") == "system" and isinstance(m["content"], str))
    if SENTRY_MARKER in system:
        return "sentry"
    if PLANNER_MARKER in system:
        return "turn2" if any(m.get("role") == "assistant" for m in messages) else "turn1"
    return "other"


def user_text(request: RecordedRequest) -> str:
    parts = []
    for m in (request.json or {}).get("messages", []):
        content = m.get("content")
        if isinstance(content, str):
            parts.append(content)
        else:
            parts.extend(p.get("text", "") for p in content if p.get("type") == "text")
    return "\n".join(parts)


@dataclass
class Brain:
    """Per-role scripted answers: a callable per role gets the request and returns reply text."""

    sentry: Callable[[RecordedRequest], str] = lambda r: "<status>not_done</status>"
    turn1: Callable[[RecordedRequest], str] = lambda r: (
        "<summary>s</summary><memory_operations></memory_operations><plan_list></plan_list>")
    turn2: Callable[[RecordedRequest], str] = lambda r: (
        "<summary>s</summary><memory_operations></memory_operations>"
        "<plan_list>[current] inspect left box</plan_list>")
    seen: dict[str, int] = field(default_factory=dict)

    def __call__(self, request: RecordedRequest) -> Scripted:
        if request.method == "GET":
            return Scripted(body={"object": "list", "data": [{"id": "test-model", "object": "model"}]})
        role = role_of(request)
        self.seen[role] = self.seen.get(role, 0) + 1
        fn: Any = {"sentry": self.sentry, "turn1": self.turn1, "turn2": self.turn2}.get(role)
        if fn is None:
            return Scripted(status=500, body={"error": {"message": f"unexpected role {role}"}})
        return Scripted(body=chat_completion(fn(request), prompt_tokens=900, completion_tokens=120))
