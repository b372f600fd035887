"""The seams of HiMe: a research script plugs its own parts in here.

Each is a `typing.Protocol`, so any object with the right methods fits; nothing has to inherit
from a HiMe class. Blocking methods (serial I/O, inference, chromadb) are plain `def`s: the
runtime calls them through `asyncio.to_thread` (or the owner's dedicated thread), never on the loop.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np

from hime.schema import ChatResult, MemoryRecord, Observation


@runtime_checkable
class Robot(Protocol):
    """An arm with cameras. connect / observe / act / disconnect, as LeRobot's robots.

    `act` takes a 7-vector: 6 joint positions (rad) and the gripper opening in [0, 1].
    `safe()` must leave the arm torque-safe whatever state it is in; the runtime calls it on
    every way out of an episode (end, Ctrl-C, fault).
    """

    camera_names: tuple[str, ...]

    def connect(self) -> None: ...
    def observe(self) -> Observation: ...
    def act(self, action: np.ndarray) -> None: ...
    def safe(self) -> None: ...
    def disconnect(self) -> None: ...


@runtime_checkable
class Policy(Protocol):
    """A subtask-conditioned visuomotor policy (a VLA, an ACT checkpoint, the scripted skills).

    `infer` returns an action chunk of shape (H, 7); it blocks and runs in a worker thread.
    """

    def reset(self) -> None: ...
    def infer(self, obs: Observation, task: str) -> np.ndarray: ...


@runtime_checkable
class Embedder(Protocol):
    """Text to unit vectors. Failures raise; they never come back as zero vectors."""

    @property
    def dim(self) -> int: ...
    def embed(self, texts: Sequence[str]) -> np.ndarray: ...


@runtime_checkable
class MemoryStore(Protocol):
    """The Planner's contextual memory: synchronous, called through `asyncio.to_thread`."""

    def create(self, tags: list[str], text: str, image: str | None = None, *, step: int = 0,
               turn: int | None = None) -> int: ...
    def update(self, id: int, *, tags: list[str] | None = None, text: str | None = None,
               image: str | None = None, step: int = 0, turn: int | None = None) -> MemoryRecord: ...
    def delete(self, id: int, *, step: int = 0, turn: int | None = None) -> None: ...
    def get(self, id: int) -> MemoryRecord | None: ...
    def query(self, q: str, k: int = 5) -> list[MemoryRecord]: ...
    def records(self) -> list[MemoryRecord]: ...
    def __len__(self) -> int: ...


@runtime_checkable
class VLMClient(Protocol):
    """An OpenAI-compatible chat endpoint.

    `messages` are OpenAI chat messages whose content parts may carry images as numpy arrays
    (`{"type": "image", "image": array}`); the client encodes them to JPEG data URLs.
    """

    async def chat(self, messages: list[dict[str, Any]], *, max_tokens: int | None = None,
                   role: str = "") -> ChatResult: ...
    async def aclose(self) -> None: ...


class Clock(Protocol):
    """Wall time for the real robot, virtual time for the simulator (see `hime.clock`)."""

    def now(self) -> float: ...
    async def sleep_until(self, t: float) -> None: ...
