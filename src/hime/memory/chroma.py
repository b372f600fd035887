"""chromadb as the durable store and vector index of contextual memory.

What the research notes on chromadb 1.5.9 taught and this module does about it:
- Vectors are computed by HiMe's embedder and passed in (`embedding_function=None`): chroma's
  default EF downloads a model at first use, which must never happen at run time.
- Cosine space is set explicitly (chroma's default is l2).
- A batch of changes is ONE `upsert` call, because one call is atomic under SIGKILL; a delete is a
  tombstone (`deleted: True`) in that same upsert, not a separate `delete` call, so a batch that
  creates, updates and deletes is still all-or-nothing, and a deleted record keeps its history
  and its id (ids are never reused: the next id is one past the highest id ever stored).
- `upsert` merges metadata, so every key is written on every upsert (None removes a key).
- `get()` is paginated (more than ~32k rows with payload fails).
- A filtered `where={"deleted": False}` query costs ~20 ms at 10k rows against ~1-2 ms plain, so
  searches over-fetch by the number of tombstones and drop them, and only fall back to the
  filter when there are many tombstones.
"""

from __future__ import annotations

import json
import logging
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Sequence
from collections.abc import Set as AbstractSet
from pathlib import Path
from typing import Any

import numpy as np

from hime.schema import MemoryRecord, RecordEvent

logger = logging.getLogger(__name__)

PAGE = 5000
MAX_OVERFETCH = 256
SCHEMA = 1


def record_metadata(record: MemoryRecord, deleted: bool) -> dict[str, Any]:
    """Flat chroma metadata; list-valued `tags` must be non-empty, so an empty list is None."""
    return {
        "deleted": deleted,
        "tags": list(record.tags) or None,
        "tags_json": json.dumps(record.tags),
        "image": record.image,
        "created_step": record.created_step,
        "updated_step": record.updated_step,
        "history": json.dumps([e.model_dump(exclude_none=True) for e in record.history]),
    }


def record_from_row(rid: str, document: str | None, meta: dict[str, Any]) -> tuple[MemoryRecord, bool]:
    history = [RecordEvent.model_validate(e) for e in json.loads(meta.get("history") or "[]")]
    record = MemoryRecord(
        id=int(rid), tags=json.loads(meta.get("tags_json") or "[]"), text=document or "",
        image=meta.get("image"), created_step=int(meta.get("created_step", 0)),
        updated_step=int(meta.get("updated_step", 0)), history=history,
    )
    return record, bool(meta.get("deleted", False))


class ChromaBackend:
    """One chroma collection; `client` is a Persistent, Ephemeral or Http client."""

    def __init__(self, client: Any, collection: str, *, kind: str, server: subprocess.Popen | None = None) -> None:
        self.client = client
        self.kind = kind
        self.collection_name = collection
        self._server = server
        self.col: Any = None

    # -- lifecycle ---------------------------------------------------------------------------

    def open(self, meta: dict[str, Any]) -> list[tuple[MemoryRecord, bool]]:
        """Open or create the collection, check it was built by the same embedder, load all rows."""
        from chromadb.errors import NotFoundError

        wanted = {"hime_schema": SCHEMA, **{f"hime_{k}": v for k, v in meta.items()}}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # embedding_function=None is "legacy"
            try:
                # get first, then create: get_or_create with differing metadata has crashed chroma 1.5
                self.col = self.client.get_collection(self.collection_name, embedding_function=None)
            except (NotFoundError, ValueError):
                self.col = self.client.create_collection(
                    self.collection_name, embedding_function=None, metadata=wanted,
                    configuration={"hnsw": {"space": "cosine"}})
        stored = self.col.metadata or {}
        for key, value in wanted.items():
            if stored.get(key) != value:
                raise ValueError(
                    f"chroma collection {self.collection_name!r} was built with {key}={stored.get(key)!r}, "
                    f"this memory uses {value!r}: vectors from different embedders are not comparable "
                    "(use another collection or the same embedder)")
        return self._load_rows()

    def _load_rows(self) -> list[tuple[MemoryRecord, bool]]:
        rows: list[tuple[MemoryRecord, bool]] = []
        offset = 0
        while True:
            page = self.col.get(limit=PAGE, offset=offset, include=["documents", "metadatas"])
            for rid, doc, meta in zip(page["ids"], page["documents"], page["metadatas"], strict=True):
                rows.append(record_from_row(rid, doc, meta or {}))
            if len(page["ids"]) < PAGE:
                return rows
            offset += PAGE

    def close(self) -> None:
        self.col = None
        if self._server is not None:
            stop_server(self._server)
            self._server = None

    # -- writes ------------------------------------------------------------------------------

    def write(self, rows: Sequence[tuple[MemoryRecord, bool, np.ndarray | None]]) -> None:
        """All rows in one upsert. Rows without a new vector keep their stored one (read back
        first, since an upsert without embeddings on a collection without an EF is refused)."""
        if not rows:
            return
        ids = [str(r.id) for r, _, _ in rows]
        keep = [str(r.id) for r, _, v in rows if v is None]
        stored: dict[str, np.ndarray] = {}
        if keep:
            got = self.col.get(ids=keep, include=["embeddings"])
            stored = {i: np.asarray(e, dtype=np.float32) for i, e in zip(got["ids"], got["embeddings"], strict=True)}
            missing = set(keep) - set(stored)
            if missing:
                raise KeyError(f"records {sorted(missing)} have no stored vector in {self.collection_name!r}")
        vectors = np.stack([v if v is not None else stored[str(r.id)] for r, _, v in rows]).astype(np.float32)
        self.col.upsert(ids=ids, embeddings=vectors, documents=[r.text for r, _, _ in rows],
                        metadatas=[record_metadata(r, d) for r, d, _ in rows])

    def bulk_load(self, records: Sequence[MemoryRecord], vectors: np.ndarray, batch: int = 5000) -> None:
        """Benchmark/migration path: many precomputed rows, several upserts (not atomic)."""
        for i in range(0, len(records), batch):
            self.write([(r, False, v) for r, v in zip(records[i:i + batch], vectors[i:i + batch], strict=True)])

    # -- reads -------------------------------------------------------------------------------

    def search(self, vectors: np.ndarray, n: int, *, candidates: Sequence[int] | None,
               exclude: AbstractSet[int], total: int) -> list[list[tuple[int, float]]]:
        """Top-n (id, cosine similarity) per query vector over live rows; `candidates` restricts
        the search to those ids (live ones, so no tombstone can come back)."""
        if total == 0 or n <= 0:
            return [[] for _ in range(len(vectors))]
        where = None
        if candidates is not None:
            if not candidates:
                return [[] for _ in range(len(vectors))]
            fetch = min(n, len(candidates))
        elif len(exclude) <= MAX_OVERFETCH:
            fetch = min(n + len(exclude), total + len(exclude))
        else:
            fetch, where = n, {"deleted": False}
        res = self.col.query(query_embeddings=np.asarray(vectors, dtype=np.float32), n_results=fetch,
                             ids=None if candidates is None else [str(i) for i in candidates],
                             where=where, include=["distances"])
        out = []
        for ids, dists in zip(res["ids"], res["distances"], strict=True):
            hits = [(int(i), 1.0 - float(d)) for i, d in zip(ids, dists, strict=True) if int(i) not in exclude]
            out.append(hits[:n])
        return out


# --------------------------------------------------------------------------------------------
# clients


def persistent(path: str | Path, collection: str) -> ChromaBackend:
    import chromadb

    Path(path).mkdir(parents=True, exist_ok=True)
    return ChromaBackend(chromadb.PersistentClient(path=str(path)), collection, kind="chroma")


def ephemeral(collection: str) -> ChromaBackend:
    import chromadb

    return ChromaBackend(chromadb.EphemeralClient(), collection, kind="ephemeral")


def http(host: str, port: int, collection: str, *, server: subprocess.Popen | None = None) -> ChromaBackend:
    import chromadb

    return ChromaBackend(chromadb.HttpClient(host=host, port=port), collection, kind="http", server=server)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_LAUNCH = "import sys, chromadb_rust_bindings as b; b.cli(['chroma', *sys.argv[1:]])"


def chroma_cli() -> list[str]:
    """The `chroma` command. It is a Python script that imports chromadb (2.7-3.4 s on the
    loaded 2-core machine) only to hand its argv to the Rust CLI; calling that directly takes
    0.1 s. Falls back to the script if the pinned chromadb ever stops exposing it."""
    try:
        import chromadb_rust_bindings

        if callable(getattr(chromadb_rust_bindings, "cli", None)):
            return [sys.executable, "-c", _LAUNCH]
    except ImportError:
        pass
    exe = Path(sys.executable).with_name("chroma")
    return [str(exe) if exe.exists() else "chroma"]


def start_server(path: str | Path, *, host: str = "127.0.0.1", port: int | None = None,
                 timeout_s: float = 30.0, log: Path | None = None) -> tuple[subprocess.Popen, int]:
    """Start `chroma run` on loopback and wait for its heartbeat; returns (process, port).

    Used for memory shared across runs or robots, and to move chroma's GIL-holding writes out of
    the control process (`backend="server"`).
    """
    import httpx

    port = port or free_port()
    Path(path).mkdir(parents=True, exist_ok=True)
    _stop_stale_server(Path(path))
    out = open(log, "ab") if log else subprocess.DEVNULL  # noqa: SIM115 - handed to the child
    proc = subprocess.Popen([*chroma_cli(), "run", "--path", str(path), "--host", host, "--port", str(port)],
                            stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    (Path(path) / PIDFILE).write_text(json.dumps({"pid": proc.pid, "port": port}))
    deadline = time.monotonic() + timeout_s
    url = f"http://{host}:{port}/api/v2/heartbeat"
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"chroma run exited with {proc.returncode} (path {path}, port {port})")
        try:
            if httpx.get(url, timeout=1.0).status_code == 200:
                return proc, port
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    stop_server(proc)
    raise TimeoutError(f"chroma run on {host}:{port} gave no heartbeat within {timeout_s:g} s")


PIDFILE = "chroma-server.json"


def _stop_stale_server(path: Path) -> None:
    """Stop a `chroma run` left on this path by an owner that was killed (SIGKILL skips close()).

    Two processes on one chroma path corrupt it (research notes), so a resumed run must not
    start a second server beside the orphan. Only a process whose command line is a chroma run
    on this very path is signalled.
    """
    import os
    import signal

    info = path / PIDFILE
    try:
        pid = int(json.loads(info.read_text())["pid"])
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except (OSError, ValueError, KeyError, TypeError):
        return
    if b"run" not in cmdline or str(path).encode() not in cmdline:
        return
    logger.warning("stopping an orphaned chroma server (pid %d) on %s", pid, path)
    os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _alive(pid):
        time.sleep(0.05)
    if _alive(pid):
        os.kill(pid, signal.SIGKILL)


def _alive(pid: int) -> bool:
    """Running, not a zombie (an exited child that its parent has not reaped yet)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[-1].split()[0] != "Z"


def stop_server(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
