"""The numpy reference backend: exact brute-force cosine search, optionally persisted.

It is the yardstick for the chroma backends (same suite, exact results) and a dependable
choice up to ~100k records (a 10k scan is ~0.3 ms). Persistence is an append-only log, one
JSON line per batch, fsynced: a batch is on disk entirely or (a torn last line after a
SIGKILL, dropped at load) not at all, so a reopened store always holds a prefix of batches.
"""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Sequence
from collections.abc import Set as AbstractSet
from pathlib import Path
from typing import Any

import numpy as np

from hime.schema import MemoryRecord

LOG_NAME = "memory.jsonl"


class NumpyBackend:
    kind = "numpy"

    def __init__(self, path: str | Path | None = None) -> None:
        self.log = Path(path) / LOG_NAME if path is not None else None
        self._index: dict[int, int] = {}   # id -> row of the matrix
        self._ids = np.zeros(0, dtype=np.int64)
        self._live = np.zeros(0, dtype=bool)
        self._mat = np.zeros((0, 0), dtype=np.float32)
        self._n = 0

    # -- lifecycle ---------------------------------------------------------------------------

    def open(self, meta: dict[str, Any]) -> list[tuple[MemoryRecord, bool]]:
        self._mat = np.zeros((0, int(meta["dim"])), dtype=np.float32)
        if self.log is None:
            return []
        self.log.parent.mkdir(parents=True, exist_ok=True)
        if not self.log.exists() or self.log.stat().st_size == 0:
            self._append({"meta": meta})
            return []
        latest: dict[int, tuple[MemoryRecord, bool]] = {}
        good = 0
        with self.log.open("rb") as f:
            for line in f:
                try:
                    entry = json.loads(line)
                except ValueError:
                    break  # a torn last batch (killed mid-write): everything before it stands
                if not line.endswith(b"\n"):
                    break
                good += len(line)
                if "meta" in entry:
                    if entry["meta"] != meta:
                        raise ValueError(f"numpy memory at {self.log} was built with {entry['meta']}, "
                                         f"this memory uses {meta}: vectors are not comparable")
                    continue
                rows = [(MemoryRecord.model_validate(r["record"]), bool(r["deleted"]),
                         _decode(r["vec"]) if r.get("vec") else None) for r in entry["rows"]]
                self._apply(rows)
                latest.update({r.id: (r, d) for r, d, _ in rows})
        if good < self.log.stat().st_size:
            with self.log.open("r+b") as f:
                f.truncate(good)
        return list(latest.values())

    def close(self) -> None:
        pass

    # -- writes ------------------------------------------------------------------------------

    def write(self, rows: Sequence[tuple[MemoryRecord, bool, np.ndarray | None]]) -> None:
        if not rows:
            return
        for r, _, v in rows:
            if v is None and r.id not in self._index:
                raise KeyError(f"record {r.id} has no stored vector")
        if self.log is not None:
            self._append({"rows": [{"record": r.model_dump(mode="json"), "deleted": d,
                                    "vec": None if v is None else _encode(v)} for r, d, v in rows]})
        self._apply(rows)

    def bulk_load(self, records: Sequence[MemoryRecord], vectors: np.ndarray, batch: int = 5000) -> None:
        for i in range(0, len(records), batch):
            self.write([(r, False, v) for r, v in zip(records[i:i + batch], vectors[i:i + batch], strict=True)])

    def _append(self, entry: dict[str, Any]) -> None:
        assert self.log is not None
        data = (json.dumps(entry, separators=(",", ":")) + "\n").encode()
        with self.log.open("ab") as f:
            size = f.tell()
            try:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            except BaseException:
                f.truncate(size)  # a torn line would swallow the next batch appended after it
                raise

    def _apply(self, rows: Sequence[tuple[MemoryRecord, bool, np.ndarray | None]]) -> None:
        new = [r.id for r, _, v in rows if r.id not in self._index]
        self._grow(self._n + len(new))
        for r, deleted, v in rows:
            row = self._index.get(r.id)
            if row is None:
                row = self._index[r.id] = self._n
                self._ids[row] = r.id
                self._n += 1
            if v is not None:
                self._mat[row] = v
            self._live[row] = not deleted

    def _grow(self, n: int) -> None:
        cap = len(self._ids)
        if n <= cap:
            return
        cap = max(n, 2 * cap, 64)
        mat = np.zeros((cap, self._mat.shape[1]), dtype=np.float32)
        mat[: self._n] = self._mat[: self._n]
        ids = np.zeros(cap, dtype=np.int64)
        ids[: self._n] = self._ids[: self._n]
        live = np.zeros(cap, dtype=bool)
        live[: self._n] = self._live[: self._n]
        self._mat, self._ids, self._live = mat, ids, live

    # -- reads -------------------------------------------------------------------------------

    def _rows_of(self, ids: Sequence[int]) -> np.ndarray:
        """Matrix rows of ids. Ids are allocated increasing and rows appended in first-write
        order, so the id column is sorted and a binary search replaces 4k dict lookups."""
        wanted = np.asarray(ids, dtype=np.int64)
        col = self._ids[: self._n]
        rows = np.searchsorted(col, wanted)
        if rows.size and (rows.max() >= self._n or not np.array_equal(col[rows], wanted)):
            rows = np.fromiter((self._index[i] for i in ids), dtype=np.int64, count=len(ids))
        return rows

    def search(self, vectors: np.ndarray, n: int, *, candidates: Sequence[int] | None,
               exclude: AbstractSet[int], total: int) -> list[list[tuple[int, float]]]:
        vecs = np.asarray(vectors, dtype=np.float32)
        if candidates is not None:
            rows = self._rows_of(candidates)
            sims, ids, count = _dot(self._mat[rows], vecs), self._ids[rows], rows.size
        else:
            live = self._live[: self._n]
            count = int(live.sum())
            sims, ids = _dot(self._mat[: self._n], vecs), self._ids[: self._n]
            if count < self._n:
                sims[:, ~live] = -np.inf
        m = min(n, count)
        if m <= 0:
            return [[] for _ in range(len(vecs))]
        out = []
        for s in sims:
            top = np.argpartition(-s, m - 1)[:m]
            top = top[np.argsort(-s[top], kind="stable")]
            out.append([(int(ids[j]), float(s[j])) for j in top])
        return out


def _dot(mat: np.ndarray, vecs: np.ndarray) -> np.ndarray:
    """Similarities (queries x rows) with numpy's own single-threaded loop, not BLAS.

    Measured on the shared 2-core machine: a BLAS matmul over 10k rows took 0.1 ms when idle
    and 13-23 ms under load (OpenBLAS threads fighting the other processes, and the control
    loop's core), while einsum stays at 0.6 ms (10k) / 7 ms (100k) either way.
    """
    return np.einsum("ij,kj->ki", mat, vecs, optimize=False)


def _encode(v: np.ndarray) -> str:
    return base64.b64encode(np.asarray(v, dtype="<f4").tobytes()).decode()


def _decode(s: str) -> np.ndarray:
    return np.frombuffer(base64.b64decode(s), dtype="<f4").astype(np.float32)
