"""Shared fixtures for the contextual-memory tests: a real `chroma run` server, backend
factories that can reopen what they opened, and embedders that fail on cue."""

from __future__ import annotations

import subprocess
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hime.errors import EmbeddingError
from hime.memory import ContextualMemory, HashingEmbedder
from hime.memory import chroma as chroma_mod

BACKENDS = ["numpy", "numpy_persistent", "ephemeral", "persistent", "http"]
REOPENABLE = {"numpy_persistent", "persistent", "http"}


@dataclass
class ChromaServer:
    proc: subprocess.Popen
    host: str
    port: int
    path: Path


@pytest.fixture(scope="module")
def chroma_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ChromaServer]:
    """`chroma run` on 127.0.0.1 (a real server process), killed at the end of the module."""
    path = tmp_path_factory.mktemp("chroma-server")
    proc, port = chroma_mod.start_server(path, log=path / "server.log")
    try:
        yield ChromaServer(proc, "127.0.0.1", port, path)
    finally:
        chroma_mod.stop_server(proc)


@dataclass
class Factory:
    """Opens memories of one backend kind; `reopen` opens the same store again."""

    kind: str
    root: Path
    server: ChromaServer | None
    collection: str = field(default_factory=lambda: f"t-{uuid.uuid4().hex[:12]}")
    opened: list[ContextualMemory] = field(default_factory=list)

    def open(self, embedder: Any = None, **kwargs: Any) -> ContextualMemory:
        embedder = embedder or HashingEmbedder()
        kw: dict[str, Any] = {"embedder": embedder, "images_dir": self.root / "images", **kwargs}
        if self.kind == "numpy":
            mem = ContextualMemory.open(backend="numpy", **kw)
        elif self.kind == "numpy_persistent":
            mem = ContextualMemory.open(self.root / "mem", backend="numpy", **kw)
        elif self.kind == "ephemeral":
            mem = ContextualMemory.open(backend="ephemeral", collection=self.collection, **kw)
        elif self.kind == "persistent":
            mem = ContextualMemory.open(self.root / "mem", backend="chroma", collection=self.collection, **kw)
        elif self.kind == "http":
            assert self.server is not None
            mem = ContextualMemory.open(backend="http", host=self.server.host, port=self.server.port,
                                        collection=self.collection, **kw)
        else:
            raise ValueError(self.kind)
        self.opened.append(mem)
        return mem

    def reopen(self, mem: ContextualMemory, **kwargs: Any) -> ContextualMemory:
        if self.kind not in REOPENABLE:
            pytest.skip(f"{self.kind} does not persist")
        mem.close()
        return self.open(embedder=mem.embedder, policy=mem.policy, budget=mem.budget, **kwargs)

    def close(self) -> None:
        for m in self.opened:
            m.close()


def make_factory(kind: str, tmp_path: Path, request: pytest.FixtureRequest) -> Factory:
    server = request.getfixturevalue("chroma_server") if kind == "http" else None
    return Factory(kind, tmp_path, server)


class FailingEmbedder(HashingEmbedder):
    """Raises EmbeddingError when a call contains `poison`, or on call number `fail_on_call`."""

    def __init__(self, *, poison: str | None = None, fail_on_call: int | None = None, dim: int = 256) -> None:
        super().__init__(dim)
        self.name = f"hashing-{dim}"  # vectors are the HashingEmbedder's: same store identity
        self.poison = poison
        self.fail_on_call = fail_on_call

    def embed(self, texts: Sequence[str]) -> np.ndarray:
        if self.fail_on_call is not None and self.calls + 1 == self.fail_on_call:
            self.calls += 1
            raise EmbeddingError("injected failure")
        if self.poison is not None and any(self.poison in t for t in texts):
            self.calls += 1
            raise EmbeddingError(f"cannot embed {self.poison!r}")
        return super().embed(texts)


def snapshot(mem: ContextualMemory) -> list[dict[str, Any]]:
    """Everything observable about a memory's contents, deleted records included."""
    return [r.model_dump() for r in mem.records(include_deleted=True)] + [{"next_id": mem.next_id, "len": len(mem)}]


def frame(value: int, shape: tuple[int, int] = (16, 24)) -> np.ndarray:
    img = np.zeros((*shape, 3), dtype=np.uint8)
    img[..., 0] = value
    img[0, 0] = (value, 255 - value, 7)
    return img


def image_files(mem: ContextualMemory) -> set[str]:
    root = mem.images.root
    return {p.name for p in root.iterdir() if not p.name.startswith(".")} if root.exists() else set()


FactoryMaker = Callable[[str], Factory]
