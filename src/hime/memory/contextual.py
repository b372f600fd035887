"""Contextual memory: the Planner's long-term store of facts (tags, text, an optional keyframe).

One class, `ContextualMemory`, over interchangeable backends (chroma persistent / ephemeral /
http / server, numpy). The class keeps an in-process mirror of the live records (tags, text,
image path, history; no vectors), so validation, exact tag lookups, `records()` and `len()`
never touch the store; the backend holds the vectors, answers nearest-neighbour searches and
makes each batch durable in one atomic write.

Retrieval (`search`/`query`), per comma-separated term of the query:
1. exact tag match (case, `_`/`-` and spacing ignored), else
2. fuzzy tag match: the term's embedding against the embeddings of the STORED tags only, above
   `tag_threshold` (the prototype inserted the term into its tag cache before scanning it, so
   every term matched itself and fuzzy lookup never worked; here query terms never enter the
   cache). Fuzzy is skipped when a tag matches exactly: MiniLM puts "left box" at cosine 0.91
   from "right box", so a fuzzy pass beside an exact hit would pull in the wrong box;
3. text top-k by embedding, above `text_threshold`.
Hits are deduplicated by id and ranked exact > fuzzy > text; within a kind current records come
before past ones, then by similarity (so a past record that matches a tag exactly still beats a
current one that only shares a word). Each term contributes at most k records.

Writes: every change goes through `_commit`, which saves keyframes, embeds all new texts and
tags in one call, enforces the policy's budget, then issues one backend write. Any failure
before or in that write leaves memory exactly as it was (new image files are removed); the
mirror is updated only after the write succeeded.
"""

from __future__ import annotations

import heapq
import logging
import re
import shutil
import tempfile
import threading
import uuid
from collections.abc import Iterable, Iterator, Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from hime.errors import EmbeddingError, HimeError
from hime.memory import images as imglib
from hime.memory.policies import ALLOWED_OPS, Modality, PolicyName, check_policy, evictions, present
from hime.protocols import Embedder
from hime.schema import MemoryOperation, MemoryRecord, RecordEvent

logger = logging.getLogger(__name__)

Backend = Literal["chroma", "ephemeral", "http", "server", "numpy"]
ImageInput = str | Path | np.ndarray | None
TERM_SPLIT = re.compile(r"[,;\n]+")

__all__ = ["ApplyResult", "ContextualMemory", "Hit", "InvalidMemoryOperation", "MemoryStoreError",
           "MemoryWriteError", "present"]


TERM_CACHE = 256
"""Query-term vectors kept for reuse across Planner turns."""


class InvalidMemoryOperation(HimeError, ValueError):
    """An operation the memory refuses (unknown or deleted id, bad image index, policy)."""


class MemoryStoreError(HimeError):
    """The backend failed (a chroma server gone, a disk error); the memory's state is unchanged."""


class MemoryWriteError(MemoryStoreError):
    """The store failed to write a batch; nothing of the batch was applied."""


class VectorBackend(Protocol):
    """What ContextualMemory needs from a store (see chroma.py and numpy_store.py)."""

    kind: str

    def open(self, meta: dict[str, Any]) -> list[tuple[MemoryRecord, bool]]: ...
    def write(self, rows: Sequence[tuple[MemoryRecord, bool, np.ndarray | None]]) -> None: ...
    def bulk_load(self, records: Sequence[MemoryRecord], vectors: np.ndarray, batch: int = 5000) -> None: ...
    def search(self, vectors: np.ndarray, n: int, *, candidates: Sequence[int] | None,
               exclude: AbstractSet[int], total: int) -> list[list[tuple[int, float]]]: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class Hit:
    """One retrieved record and why: `match` is exact_tag, fuzzy_tag or text."""

    record: MemoryRecord
    match: Literal["exact_tag", "fuzzy_tag", "text"]
    score: float
    term: str

    @property
    def tier(self) -> int:
        return {"exact_tag": 2, "fuzzy_tag": 1, "text": 0}[self.match]


@dataclass(frozen=True)
class ApplyResult:
    """Ids a batch created, updated, deleted, and the budget evicted. Iterating gives all of them."""

    created: list[int] = field(default_factory=list)
    updated: list[int] = field(default_factory=list)
    deleted: list[int] = field(default_factory=list)
    evicted: list[int] = field(default_factory=list)

    @property
    def ids(self) -> list[int]:
        return [*self.created, *self.updated, *self.deleted, *self.evicted]

    def __iter__(self) -> Iterator[int]:
        return iter(self.ids)

    def __len__(self) -> int:
        return len(self.ids)


@dataclass
class _Write:
    op: Literal["CREATE", "UPDATE", "DELETE"]
    id: int | None = None
    tags: list[str] | None = None
    text: str | None = None
    image: ImageInput = None


def _rank(hit: Hit) -> tuple[int, bool, float, int]:
    """Tag hits before text hits; within a kind, current before past, then by similarity, then
    newest first (an exact tag match ties at 1.0, and the newer fact is the likelier current)."""
    return (-hit.tier, hit.record.is_past, -hit.score, -hit.record.id)


def tag_key(tag: str) -> str:
    """The form tags are matched in: lower case, `_` and `-` as spaces, single spaces."""
    return " ".join(tag.lower().replace("_", " ").replace("-", " ").split())


def clean_tags(tags: Iterable[str]) -> list[str]:
    if isinstance(tags, str):
        tags = [tags]
    out: list[str] = []
    seen: set[str] = set()
    for t in tags:
        if not isinstance(t, str):
            raise TypeError(f"tags must be strings, got {type(t).__name__}")
        t = " ".join(t.split())
        if t and tag_key(t) not in seen:
            seen.add(tag_key(t))
            out.append(t)
    return out


def document(record: MemoryRecord) -> str:
    """What a record's vector embeds: its tags and text together, so a text query can find a
    record by the words of either."""
    tags = ", ".join(tag_key(t) for t in record.tags)
    return f"{tags}: {record.text}" if tags and record.text else (record.text or tags)


class ContextualMemory:
    """See the module docstring. Thread-safe: writes and searches take one lock; `validate`,
    `get`, `len` and `records` read an immutable snapshot without it, so the Planner can validate
    on the event loop while a batch is being written in a worker thread."""

    def __init__(self, backend: VectorBackend, embedder: Embedder, *, policy: PolicyName = "active",
                 budget: int | None = None, images_dir: str | Path, tag_threshold: float | None = None,
                 text_threshold: float | None = None, owns_images_dir: bool = False) -> None:
        check_policy(policy, budget)
        self.backend = backend
        self.embedder = embedder
        self.policy: PolicyName = policy
        self.budget = budget
        self.images = imglib.ImageDir(images_dir)
        self.tag_threshold = tag_threshold if tag_threshold is not None else getattr(embedder, "tag_threshold", 0.75)
        self.text_threshold = text_threshold if text_threshold is not None else getattr(embedder, "text_threshold", 0.1)
        self._owns_images_dir = owns_images_dir
        self._lock = threading.RLock()
        self._live: dict[int, MemoryRecord] = {}
        self._dead: dict[int, MemoryRecord] = {}
        self._tag_index: dict[str, set[int]] = {}
        self._tag_vecs: dict[str, np.ndarray] = {}
        self._term_vecs: dict[str, np.ndarray] = {}  # recent query terms (not tags), oldest first
        self._tag_matrix: tuple[list[str], np.ndarray] | None = None
        self._past: set[int] = set()  # live records marked past (MemoryRecord.is_past), for ranking
        self._next_id = 1
        self._closed = False
        meta = {"embedder": getattr(embedder, "name", type(embedder).__name__), "dim": int(embedder.dim)}
        for record, deleted in backend.open(meta):
            (self._dead if deleted else self._live)[record.id] = record
        self._next_id = max([*self._live, *self._dead], default=0) + 1
        for record in self._live.values():
            self._index_tags(record)
        self._past = {r.id for r in self._live.values() if r.is_past}

    # -- construction ------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | Path | None = None, *, backend: Backend = "chroma", embedder: Embedder | None = None,
             policy: PolicyName = "active", budget: int | None = None, images_dir: str | Path | None = None,
             host: str | None = None, port: int | None = None, collection: str | None = None,
             tag_threshold: float | None = None, text_threshold: float | None = None) -> ContextualMemory:
        """Open (or create) a memory.

        backend: "chroma" (PersistentClient at `path`; `path=None` means in memory, i.e.
        ephemeral), "ephemeral", "http" (a running `chroma run` at host:port), "server" (start
        `chroma run --path path` on loopback and talk to it over HTTP, so chroma's GIL-holding
        writes happen outside this process), "numpy" (exact reference; persisted as an
        append-only log when `path` is given). An ephemeral store gets a unique collection name
        unless one is given, because EphemeralClients share one in-process system.
        `images_dir` defaults to `<path>/images`, or a temporary directory removed at close.
        """
        from hime.memory import chroma
        from hime.memory.embedders import MiniLMEmbedder
        from hime.memory.numpy_store import NumpyBackend

        check_policy(policy, budget)
        embedder = embedder if embedder is not None else MiniLMEmbedder()
        name = collection or "hime"
        if backend == "chroma" and path is None:
            backend = "ephemeral"
        store: VectorBackend
        if backend == "chroma":
            store = chroma.persistent(path, name)  # type: ignore[arg-type]
        elif backend == "ephemeral":
            store = chroma.ephemeral(collection or f"hime-{uuid.uuid4().hex[:12]}")
        elif backend == "http":
            if host is None or port is None:
                raise ValueError("backend 'http' needs host and port of a `chroma run` server")
            store = chroma.http(host, port, name)
        elif backend == "server":
            if path is None:
                raise ValueError("backend 'server' needs a path for the chroma server's data")
            proc, port = chroma.start_server(Path(path), host=host or "127.0.0.1", port=port,
                                             log=Path(path) / "chroma-server.log")
            store = chroma.http(host or "127.0.0.1", port, name, server=proc)
        elif backend == "numpy":
            store = NumpyBackend(path)
        else:
            raise ValueError(f"unknown memory backend {backend!r}; known: chroma, ephemeral, http, server, numpy")
        owns = images_dir is None and path is None
        if images_dir is None:
            images_dir = Path(path) / "images" if path is not None else Path(tempfile.mkdtemp(prefix="hime-images-"))
        try:
            return cls(store, embedder, policy=policy, budget=budget, images_dir=images_dir,
                       tag_threshold=tag_threshold, text_threshold=text_threshold, owns_images_dir=owns)
        except BaseException:
            store.close()
            raise

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self.backend.close()
            if self._owns_images_dir:
                shutil.rmtree(self.images.root, ignore_errors=True)

    def __enter__(self) -> ContextualMemory:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- reads -------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self._live)

    def get(self, id: int) -> MemoryRecord | None:
        """A live record; None for unknown or deleted ids (see `history` for those)."""
        return self._live.get(id)

    def history(self, id: int) -> list[RecordEvent]:
        """The life of any record ever stored, deleted ones included."""
        record = self._live.get(id) or self._dead.get(id)
        if record is None:
            raise KeyError(f"no memory record {id}")
        return list(record.history)

    def records(self, *, include_deleted: bool = False) -> list[MemoryRecord]:
        out = list(self._live.values()) + (list(self._dead.values()) if include_deleted else [])
        return sorted(out, key=lambda r: r.id)

    @property
    def next_id(self) -> int:
        return self._next_id

    def query(self, q: str, k: int = 5, *, tags: Sequence[str] | None = None) -> list[MemoryRecord]:
        return [h.record for h in self.search(q, k, tags=tags)]

    def search(self, q: str, k: int = 5, *, tags: Sequence[str] | None = None) -> list[Hit]:
        """Ranked hits for `q` (see module docstring); `tags` restricts them to records having
        one of these tags exactly."""
        terms = [t.strip() for t in TERM_SPLIT.split(q or "") if t.strip()]
        if not terms or k <= 0:
            return []
        with self._lock:
            self._check_open()
            if not self._live:
                return []
            candidates: set[int] | None = None
            if tags is not None:
                candidates = set().union(*(self._tag_index.get(tag_key(t), set()) for t in tags)) if tags else set()
                if not candidates:
                    return []
            self._ensure_tag_vectors()
            vecs = self._embed_terms([tag_key(t) or t for t in terms])
            try:
                text_hits = self.backend.search(
                    vecs, k, candidates=None if candidates is None else sorted(candidates),
                    exclude=self._dead.keys(), total=len(self._live))
            except Exception as exc:
                raise MemoryStoreError(f"memory store ({self.backend.kind}) failed to search: {exc}") from exc
            best: dict[int, Hit] = {}
            for term, vec, texts in zip(terms, vecs, text_hits, strict=True):
                for hit in self._term_hits(term, vec, texts, candidates, k):
                    old = best.get(hit.record.id)
                    if old is None or (hit.tier, hit.score) > (old.tier, old.score):
                        best[hit.record.id] = hit
        return sorted(best.values(), key=_rank)

    def _term_hits(self, term: str, vec: np.ndarray, texts: list[tuple[int, float]],
                   candidates: set[int] | None, k: int) -> list[Hit]:
        hits: dict[int, Hit] = {}
        exact = self._tag_index.get(tag_key(term))
        if exact:
            for rid in self._top_tagged(exact, k, candidates):
                hits[rid] = Hit(self._live[rid], "exact_tag", 1.0, term)
        elif self._tag_matrix is not None and self._tag_matrix[0]:
            keys, mat = self._tag_matrix
            sims = mat @ vec
            for j in sorted(np.flatnonzero(sims >= self.tag_threshold), key=lambda j: -sims[j]):
                for rid in self._top_tagged(self._tag_index[keys[j]], k, candidates):
                    if rid not in hits:  # best-scoring tag first, so the first score is the best
                        hits[rid] = Hit(self._live[rid], "fuzzy_tag", float(sims[j]), term)
        for rid, sim in texts:
            if sim >= self.text_threshold and rid in self._live and rid not in hits and \
                    (candidates is None or rid in candidates):
                hits[rid] = Hit(self._live[rid], "text", sim, term)
        return heapq.nsmallest(k, hits.values(), key=_rank)

    def _top_tagged(self, ids: set[int], k: int, candidates: set[int] | None) -> list[int]:
        """The k records of one tag that rank first (current before past, newest first), in
        set operations rather than a Hit per record: a common tag may carry thousands."""
        pool = ids if candidates is None else ids & candidates
        top = heapq.nlargest(k, pool - self._past)
        if len(top) < k:
            top += heapq.nlargest(k - len(top), pool & self._past)
        return top

    def _embed_terms(self, keys: list[str]) -> np.ndarray:
        """Query-term vectors, reusing stored tags' vectors and recent terms' (a Planner asks for
        the same few tags every turn). Kept apart from `_tag_vecs` on purpose: a query term must
        never become a "stored tag" that matches itself (the prototype's retrieval bug)."""
        missing = [t for t in dict.fromkeys(keys) if t not in self._tag_vecs and t not in self._term_vecs]
        if missing:
            for key, vec in zip(missing, self.embedder.embed(missing), strict=True):
                self._term_vecs[key] = vec
            while len(self._term_vecs) > TERM_CACHE:
                self._term_vecs.pop(next(iter(self._term_vecs)))
        return np.stack([self._tag_vecs[t] if t in self._tag_vecs else self._term_vecs[t] for t in keys])

    def _ensure_tag_vectors(self) -> None:
        """Embed stored tags that have no vector yet (after a reopen); never a query term."""
        missing = [t for t in self._tag_index if t not in self._tag_vecs]
        if missing:
            self._tag_vecs.update(zip(missing, self.embedder.embed(missing), strict=True))
            self._tag_matrix = None
        if self._tag_matrix is None:
            keys = sorted(self._tag_index)
            mat = np.stack([self._tag_vecs[t] for t in keys]) if keys else np.zeros((0, self.embedder.dim), np.float32)
            self._tag_matrix = (keys, mat)

    def load_image(self, record: MemoryRecord) -> np.ndarray | None:
        if not record.image:
            return None
        path = self.images.resolve(record.image)
        try:
            return imglib.load(path)
        except (OSError, ValueError) as exc:  # missing or unreadable: the record still has its text
            logger.warning("memory record %d: keyframe %s unreadable: %s", record.id, record.image, exc)
            return None

    def present(self, record: MemoryRecord, modality: Modality) -> MemoryRecord:
        return present(record, modality)

    # -- single writes -----------------------------------------------------------------------

    def create(self, tags: Sequence[str], text: str, image: ImageInput = None, *, step: int = 0,
               turn: int | None = None) -> int:
        self._check_allowed("CREATE")
        return self._commit([_Write("CREATE", tags=list(tags), text=text, image=image)], step, turn).created[0]

    def update(self, id: int, *, tags: Sequence[str] | None = None, text: str | None = None,
               image: ImageInput = None, step: int = 0, turn: int | None = None) -> MemoryRecord:
        self._check_allowed("UPDATE")
        self._commit([_Write("UPDATE", id=id, tags=None if tags is None else list(tags), text=text, image=image)],
                     step, turn)
        return self._live[id]

    def delete(self, id: int, *, step: int = 0, turn: int | None = None) -> None:
        self._check_allowed("DELETE")
        self._commit([_Write("DELETE", id=id)], step, turn)

    def _check_allowed(self, op: str) -> None:
        if op not in ALLOWED_OPS[self.policy]:
            raise InvalidMemoryOperation(f"{op} is not allowed by memory policy {self.policy!r}")

    # -- the Planner's batch path ------------------------------------------------------------

    def validate(self, ops: Sequence[MemoryOperation], *, n_images: int
                 ) -> tuple[list[MemoryOperation], list[tuple[MemoryOperation, str]]]:
        """(valid writes, rejected with reason), checked in order as if applied one by one.
        QUERY ops are neither: they are reads. Never touches the store."""
        valid: list[MemoryOperation] = []
        rejected: list[tuple[MemoryOperation, str]] = []
        snap = self._live  # no lock: commits swap in new dicts, so this is a consistent snapshot
        live = set(snap)
        for op in ops:
            if op.type == "QUERY":
                continue
            reason = self._reject_reason(op, live, snap, n_images)
            if reason:
                rejected.append((op, reason))
                continue
            valid.append(op)
            if op.type == "DELETE":
                live.discard(op.id)  # type: ignore[arg-type]
        return valid, rejected

    def _reject_reason(self, op: MemoryOperation, live: set[int], snap: dict[int, MemoryRecord],
                       n_images: int) -> str | None:
        if op.type not in ALLOWED_OPS[self.policy]:
            return f"{op.type} is not allowed by memory policy {self.policy!r}"
        if op.image_index is not None and not 1 <= op.image_index <= n_images:
            return f"image_index {op.image_index} is outside 1..{n_images}"
        if op.type == "CREATE":
            if not clean_tags(op.tags) and not (op.text or "").strip():
                return "CREATE needs tags or text"
            return None
        if op.id is None:
            return f"{op.type} needs an id"
        if op.id not in live:
            why = "was deleted" if op.id in self._dead or op.id < self._next_id else "does not exist"
            return f"record {op.id} {why}"
        if op.type == "UPDATE":
            if not op.tags and op.text is None and op.image_index is None:
                return "UPDATE changes nothing"
            current = snap[op.id]
            if not clean_tags(op.tags or current.tags) and not (current.text if op.text is None else op.text).strip():
                return f"UPDATE would leave record {op.id} with neither tags nor text"
        return None

    def apply(self, ops: Sequence[MemoryOperation], *, images: Sequence[np.ndarray], step: int,
              turn: int | None = None) -> ApplyResult:
        """Apply the CREATE/UPDATE/DELETE ops all-or-nothing; raises InvalidMemoryOperation if
        any of them is invalid (call `validate` first to drop those), EmbeddingError or
        MemoryWriteError on failure, leaving memory unchanged in every case."""
        valid, rejected = self.validate(ops, n_images=len(images))
        if rejected:
            raise InvalidMemoryOperation("; ".join(f"{op.type}{'' if op.id is None else f' {op.id}'}: {why}"
                                                   for op, why in rejected))
        writes = []
        for op in valid:
            image = images[op.image_index - 1] if op.image_index is not None else None
            if op.type == "CREATE":
                writes.append(_Write("CREATE", tags=op.tags, text=op.text or "", image=image))
            elif op.type == "UPDATE":
                writes.append(_Write("UPDATE", id=op.id, tags=op.tags or None, text=op.text, image=image))
            else:
                writes.append(_Write("DELETE", id=op.id))
        return self._commit(writes, step, turn)

    # -- the one write path ------------------------------------------------------------------

    def _commit(self, writes: Sequence[_Write], step: int, turn: int | None) -> ApplyResult:
        with self._lock:
            self._check_open()
            new_files: list[Path] = []
            try:
                return self._commit_locked(writes, step, turn, new_files)
            except BaseException:
                self.images.discard(new_files)
                raise

    def _commit_locked(self, writes: Sequence[_Write], step: int, turn: int | None,
                       new_files: list[Path]) -> ApplyResult:
        live = dict(self._live)
        changed: dict[int, tuple[MemoryRecord, bool]] = {}
        reembed: set[int] = set()
        result = ApplyResult()
        next_id = self._next_id
        for w in writes:
            image = self._store_image(w.image, new_files)
            if w.op == "CREATE":
                tags, text = clean_tags(w.tags or []), (w.text or "").strip()
                if not tags and not text:
                    raise InvalidMemoryOperation("CREATE needs tags or text")
                rid, next_id = next_id, next_id + 1
                rec = MemoryRecord(id=rid, tags=tags, text=text, image=image, created_step=step, updated_step=step,
                                   history=[RecordEvent(op="CREATE", step=step, turn=turn, tags=tags, text=text,
                                                        image=image)])
                live[rid] = rec
                changed[rid] = (rec, False)
                reembed.add(rid)
                result.created.append(rid)
                continue
            old = live.get(w.id) if w.id is not None else None
            if old is None:
                raise InvalidMemoryOperation(f"{w.op}: record {w.id} does not exist or was deleted")
            if w.op == "UPDATE":
                tags = clean_tags(w.tags) if w.tags is not None else None
                text = w.text.strip() if w.text is not None else None
                event = RecordEvent(op="UPDATE", step=step, turn=turn, tags=tags, text=text, image=image)
                rec = old.model_copy(update={
                    "tags": old.tags if tags is None else tags, "text": old.text if text is None else text,
                    "image": image or old.image, "updated_step": step, "history": [*old.history, event]})
                if not rec.tags and not rec.text:
                    raise InvalidMemoryOperation(f"UPDATE would leave record {old.id} with neither tags nor text")
                live[old.id] = rec
                changed[old.id] = (rec, False)
                if document(rec) != document(old):
                    reembed.add(old.id)
                if old.id not in result.created and old.id not in result.updated:
                    result.updated.append(old.id)
            else:
                self._tombstone(old, live, changed, step, turn, None)
                result.deleted.append(old.id)
        touched = set(result.created) | set(result.updated)
        for rid in evictions(self.policy, self.budget, live, touched):
            self._tombstone(live[rid], live, changed, step, turn, f"(evicted by the {self.policy} budget of {self.budget})")
            result.evicted.append(rid)
        # A record created and evicted by the same batch is still stored (as a tombstone with a
        # vector), so its id stays taken after a reopen.
        vectors, tag_vecs = self._embed_changes(changed, reembed)
        rows = [(rec, deleted, vectors.get(rid)) for rid, (rec, deleted) in changed.items()]
        try:
            self.backend.write(rows)
        except Exception as exc:
            raise MemoryWriteError(f"memory store ({self.backend.kind}) failed to write {len(rows)} records: "
                                   f"{exc}") from exc
        self._install(changed, next_id, tag_vecs)
        return result

    def _tombstone(self, old: MemoryRecord, live: dict[int, MemoryRecord],
                   changed: dict[int, tuple[MemoryRecord, bool]], step: int, turn: int | None, note: str | None) -> None:
        rec = old.model_copy(update={"history": [*old.history, RecordEvent(op="DELETE", step=step, turn=turn,
                                                                            text=note)]})
        del live[old.id]
        changed[old.id] = (rec, True)

    def _embed_changes(self, changed: dict[int, tuple[MemoryRecord, bool]], reembed: set[int]
                       ) -> tuple[dict[int, np.ndarray], dict[str, np.ndarray]]:
        """One embed call for the new documents and the new tags; raises before any write."""
        ids = sorted(reembed)
        new_tags = sorted({tag_key(t) for rid in ids for t in changed[rid][0].tags} - set(self._tag_vecs))
        texts = [document(changed[rid][0]) for rid in ids] + new_tags
        if not texts:
            return {}, {}
        vecs = np.asarray(self.embedder.embed(texts), dtype=np.float32)
        if vecs.shape != (len(texts), self.embedder.dim):
            raise EmbeddingError(f"embedder returned shape {vecs.shape} for {len(texts)} texts of dim {self.embedder.dim}")
        return dict(zip(ids, vecs[: len(ids)], strict=True)), dict(zip(new_tags, vecs[len(ids):], strict=True))

    def _install(self, changed: dict[int, tuple[MemoryRecord, bool]], next_id: int,
                 tag_vecs: dict[str, np.ndarray]) -> None:
        """Make a written batch visible; then drop keyframes no live record uses any more."""
        released: list[str] = []
        live, dead, past = dict(self._live), dict(self._dead), set(self._past)
        for rid, (rec, deleted) in changed.items():
            old = live.pop(rid, None)
            past.discard(rid)
            if old is not None:
                self._unindex_tags(old)
                released += [old.image] if old.image else []
            if deleted:
                dead[rid] = rec
                released += [rec.image] if rec.image else []
            else:
                live[rid] = rec
                self._index_tags(rec)
                if rec.is_past:
                    past.add(rid)
        # Swapped in whole, so lock-free readers (validate on the event loop, len, get) never
        # see a half-installed batch.
        self._live, self._dead, self._past = live, dead, past
        self._next_id = next_id
        self._tag_vecs.update(tag_vecs)
        self._tag_matrix = None
        used = {Path(r.image).name for r in self._live.values() if r.image}
        self.images.collect(released, used)

    def _store_image(self, image: ImageInput, new_files: list[Path]) -> str | None:
        if image is None:
            return None
        if isinstance(image, np.ndarray):
            path, fresh = self.images.save_array(image)
        else:
            path, fresh = self.images.import_file(image)
        if fresh:
            new_files.append(path)
        return str(path)

    def _index_tags(self, record: MemoryRecord) -> None:
        for t in record.tags:
            self._tag_index.setdefault(tag_key(t), set()).add(record.id)

    def _unindex_tags(self, record: MemoryRecord) -> None:
        for t in record.tags:
            ids = self._tag_index.get(tag_key(t))
            if ids is not None:
                ids.discard(record.id)
                if not ids:
                    del self._tag_index[tag_key(t)]

    def _check_open(self) -> None:
        if self._closed:
            raise HimeError("contextual memory is closed")

    # -- bulk path (benchmarks, migrations) --------------------------------------------------

    def bulk_load(self, records: Sequence[tuple[list[str], str]], vectors: np.ndarray, *, step: int = 0) -> list[int]:
        """Many (tags, text) records with precomputed vectors, in backend-sized batches: not
        atomic as a whole, and no budget; for benchmarks and migrating an existing memory."""
        with self._lock:
            start = self._next_id
            recs = [MemoryRecord(id=start + i, tags=clean_tags(t), text=x, created_step=step, updated_step=step,
                                 history=[RecordEvent(op="CREATE", step=step)]) for i, (t, x) in enumerate(records)]
            self.backend.bulk_load(recs, np.asarray(vectors, dtype=np.float32))
            live = dict(self._live)
            for r in recs:
                live[r.id] = r
                self._index_tags(r)
            self._past |= {r.id for r in recs if r.is_past}
            self._live = live
            self._next_id = start + len(recs)
            self._tag_matrix = None
            return [r.id for r in recs]
