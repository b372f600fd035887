"""Durability: a writer SIGKILLed mid-episode leaves a store that opens cleanly and holds a
prefix of complete batches; the `server` backend (chroma run owned by the memory) persists."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from hime.memory import ContextualMemory, HashingEmbedder, MemoryStoreError, MemoryWriteError
from hime.schema import MemoryOperation

WRITER = textwrap.dedent("""
    import sys
    from hime.memory import ContextualMemory, HashingEmbedder
    from hime.schema import MemoryOperation
    path, backend = sys.argv[1], sys.argv[2]
    mem = ContextualMemory.open(path, backend=backend, embedder=HashingEmbedder())
    print("open", mem.next_id, flush=True)
    i = 0
    while True:
        ops = [MemoryOperation(type="CREATE", tags=[f"batch {i}"], text=f"batch {i} part {j} " + "x" * 200)
               for j in range(3)]
        mem.apply(ops, images=[], step=i, turn=i)
        print("ack", i, flush=True)
        i += 1
""")


def run_and_kill(path: Path, backend: str, min_acks: int) -> int:
    """Start a writer, SIGKILL it once it acknowledged `min_acks` batches; returns acks seen."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path), backend], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)
    acks = 0
    deadline = time.monotonic() + 60
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("ack"):
                acks += 1
                if acks >= min_acks:
                    break
            assert time.monotonic() < deadline, "writer too slow"
        time.sleep(0.013)  # land the kill somewhere inside a later batch
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read() if proc.stderr else ""
    return acks


@pytest.mark.parametrize("backend", ["chroma", "numpy"])
def test_sigkill_leaves_a_clean_prefix(tmp_path: Path, backend: str) -> None:
    path = tmp_path / "memory"
    acks = run_and_kill(path, backend, min_acks=12)
    mem = ContextualMemory.open(path, backend=backend, embedder=HashingEmbedder())
    n = len(mem)
    assert n % 3 == 0 and acks * 3 <= n  # whole batches only, nothing acknowledged lost
    records = mem.records()
    assert [r.id for r in records] == list(range(1, n + 1))  # a prefix, no holes
    for r in records:
        batch, part = divmod(r.id - 1, 3)
        assert r.tags == [f"batch {batch}"] and r.text == f"batch {batch} part {part} " + "x" * 200
        assert [(e.op, e.turn) for e in r.history] == [("CREATE", batch)]
    assert mem.query(f"batch {batch}")[0].tags == [f"batch {batch}"]
    assert mem.create(["after"], "the store takes writes again") == n + 1
    mem.close()
    # a second crash on the recovered store, then a second recovery
    acks2 = run_and_kill(path, backend, min_acks=2)
    with ContextualMemory.open(path, backend=backend, embedder=HashingEmbedder()) as again:
        assert len(again) >= n + 1 + acks2 * 3 and (len(again) - n - 1) % 3 == 0


def test_server_backend_persists_and_replaces_an_orphan(tmp_path: Path) -> None:
    """`server` keeps chroma in its own process. An owner killed with SIGKILL cannot stop that
    process, and two servers on one path would corrupt it, so the next open stops the orphan.
    A server that dies mid-episode surfaces as HimeError, never as a half-applied batch."""
    from hime.memory import chroma

    path = tmp_path / "memory"
    mem = ContextualMemory.open(path, backend="server", embedder=HashingEmbedder())
    first = mem.backend._server
    a = mem.create(["left box"], "holds a red block", step=4, turn=1)
    mem.delete(mem.create(["tmp"], "gone"))
    mem.close()
    assert first is not None and first.poll() is not None  # close() stops the server it started
    orphan, _ = chroma.start_server(path)  # as if an owner died: nobody will stop this server
    with ContextualMemory.open(path, backend="server", embedder=HashingEmbedder()) as again:
        assert orphan.wait(timeout=15) is not None  # stopped, not left running beside the new one
        assert [r.id for r in again.records()] == [a] and again.next_id == 3
        assert again.query("left box")[0].history[0].turn == 1
        server = again.backend._server
        assert server is not None
        # the server dies mid-episode: HimeErrors (the Planner logs a fault), state unchanged
        server.kill()
        server.wait(timeout=10)
        with pytest.raises(MemoryWriteError):
            again.apply([MemoryOperation(type="UPDATE", id=a, text="changed")], images=[], step=1, turn=1)
        with pytest.raises(MemoryStoreError):
            again.query("red block")
        assert again.get(a).text == "holds a red block" and len(again) == 1

