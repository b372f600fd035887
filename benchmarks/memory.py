"""Contextual memory: query latency per backend and size, and event-loop lag during writes.

    .venv/bin/python benchmarks/memory.py                      # everything (several minutes)
    .venv/bin/python benchmarks/memory.py --sizes 1000 10000 --backends numpy chroma --no-lag

Part 1, query latency: `ContextualMemory.query(q, k=5)` end to end (term split, exact and fuzzy
tag lookup, text top-k from the backend) with templated robot-memory records over a 50-tag
vocabulary, plain and tag-filtered (`tags=[one tag]`, ~2% of the records). Records are
bulk-loaded with precomputed vectors so that 100k is affordable; queries are embedded by the
hashing embedder (~0.05 ms) so the figures are the store's; the local MiniLM adds the query
embedding time printed separately. Goal: p50 <= 5 ms at 10k.

Part 2, loop lag: an asyncio loop ticks every 2 ms and records how late each tick is, while a
"Planner turn" writes 10 records (MiniLM embeddings, 3 of them with a 224x448 keyframe) through
`asyncio.to_thread` every 0.5 s. A bare ticker runs in a separate process over the same window, so
pauses of the machine itself (2 shared cores) show in both. Goal: no lag beyond the bare loop's.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from hime.memory import ContextualMemory, HashingEmbedder, MiniLMEmbedder
from hime.schema import MemoryOperation

OBJECTS = ["red block", "blue ball", "green cube", "yellow duck", "toy car", "tomato", "cheese", "lettuce",
           "croissant", "mushroom"]
PLACES = ["left box", "middle box", "right box", "plate", "bowl", "spot 1", "spot 2", "spot 3", "recipe card",
          "table"]
TAGS = [f"{o}" for o in OBJECTS] + [f"{p}" for p in PLACES] + [f"tag{i}" for i in range(30)]
QUERIES = ["where is the red block", "what is inside the left box", "yellow duck original spot",
           "how many tomatoes per serving", "what did the human put in the bowl", "favourite object of Lily",
           "blue ball position", "toy car on the plate", "recipe card ingredients", "middle box contents"]


def corpus(n: int, rng: np.random.Generator) -> list[tuple[list[str], str]]:
    out = []
    for i in range(n):
        o, p = OBJECTS[rng.integers(len(OBJECTS))], PLACES[rng.integers(len(PLACES))]
        tags = [TAGS[j] for j in rng.choice(len(TAGS), size=int(rng.integers(1, 4)), replace=False)]
        out.append((tags, f"step {i}: the {o} is in the {p}" + (" (past)" if i % 7 == 0 else "")))
    return out


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def open_backend(kind: str, root: Path, embedder, server) -> ContextualMemory:
    name = f"bench-{time.monotonic_ns()}"
    if kind == "numpy":
        return ContextualMemory.open(backend="numpy", embedder=embedder, images_dir=root / "img")
    if kind == "ephemeral":
        return ContextualMemory.open(backend="ephemeral", embedder=embedder, collection=name, images_dir=root / "img")
    if kind == "chroma":
        return ContextualMemory.open(root / f"chroma-{name}", backend="chroma", embedder=embedder)
    if kind == "http":
        return ContextualMemory.open(backend="http", host="127.0.0.1", port=server[1], embedder=embedder,
                                     collection=name, images_dir=root / "img")
    raise ValueError(kind)


def bench_queries(kind: str, n: int, root: Path, server, repeats: int) -> dict:
    rng = np.random.default_rng(n)
    emb = HashingEmbedder(384)
    docs = corpus(n, rng)
    texts = [f"{', '.join(t)}: {x}" for t, x in docs]
    vecs = np.concatenate([emb.embed(texts[i:i + 5000]) for i in range(0, n, 5000)])
    mem = open_backend(kind, root, emb, server)
    t0 = time.perf_counter()
    mem.bulk_load(docs, vecs)
    load_s = time.perf_counter() - t0
    queries = [QUERIES[i % len(QUERIES)] for i in range(repeats)]
    for q in queries[:5]:
        mem.query(q)  # warm the index and the tag vectors
    out = {"backend": kind, "n": n, "load_s": round(load_s, 2)}
    for label, tags in [("plain", None), ("tag", ["tag7"])]:
        times = []
        for q in queries:
            t = time.perf_counter()
            mem.query(q, k=5, tags=tags)
            times.append((time.perf_counter() - t) * 1e3)
        out[f"{label}_p50_ms"], out[f"{label}_p99_ms"] = round(pct(times, 50), 3), round(pct(times, 99), 3)
    mem.close()
    return out


# -- loop lag --------------------------------------------------------------------------------

TICK_S = 0.002
BARE = textwrap.dedent(f"""
    import asyncio, json, sys, time
    async def main(duration):
        lags, t_end = [], time.perf_counter() + duration
        while time.perf_counter() < t_end:
            t = time.perf_counter()
            await asyncio.sleep({TICK_S})
            lags.append((time.perf_counter() - t - {TICK_S}) * 1e3)
        print(json.dumps(lags))
    asyncio.run(main(float(sys.argv[1])))
""")


async def ticker(duration: float) -> list[float]:
    lags, t_end = [], time.perf_counter() + duration
    while time.perf_counter() < t_end:
        t = time.perf_counter()
        await asyncio.sleep(TICK_S)
        lags.append((time.perf_counter() - t - TICK_S) * 1e3)
    return lags


def turn_ops(turn: int) -> list[MemoryOperation]:
    return [MemoryOperation(type="CREATE", tags=[PLACES[(turn + j) % 10], f"turn {turn}"],
                            text=f"turn {turn} fact {j}: the {OBJECTS[(turn * 3 + j) % 10]} is in the "
                                 f"{PLACES[(turn + j) % 10]}", image_index=(j % 3) + 1 if j < 3 else None)
            for j in range(10)]


async def lag_window(mem: ContextualMemory | None, duration: float, frames: list[np.ndarray]) -> dict:
    bare = subprocess.Popen([sys.executable, "-c", BARE, str(duration)], stdout=subprocess.PIPE, text=True)
    write_ms: list[float] = []

    async def planner() -> None:
        turn = 0
        t_end = time.perf_counter() + duration - 0.3
        while mem is not None and time.perf_counter() < t_end:
            t = time.perf_counter()
            await asyncio.to_thread(mem.apply, turn_ops(turn), images=frames, step=turn, turn=turn)
            write_ms.append((time.perf_counter() - t) * 1e3)
            turn += 1
            await asyncio.sleep(0.5)

    lags, _ = await asyncio.gather(ticker(duration), planner())
    out, _ = bare.communicate(timeout=duration + 30)
    bare_lags = json.loads(out)
    return {"loop_p50_ms": round(pct(lags, 50), 2), "loop_p99_ms": round(pct(lags, 99), 2),
            "loop_max_ms": round(max(lags), 1), "bare_p50_ms": round(pct(bare_lags, 50), 2),
            "bare_p99_ms": round(pct(bare_lags, 99), 2), "bare_max_ms": round(max(bare_lags), 1),
            "turns": len(write_ms), "turn_write_p50_ms": round(pct(write_ms, 50), 1) if write_ms else None}


def camera_like(rng: np.random.Generator) -> np.ndarray:
    """A 224x448 frame that compresses like a rendered scene (smooth shading, objects, sensor
    noise), not like uniform noise, which PNG cannot compress at all."""
    y, x = np.mgrid[0:224, 0:448]
    img = np.stack([(x // 3) % 256, (y + x // 4) % 256, np.full_like(x, 90)], axis=-1).astype(np.int16)
    for _ in range(6):
        r, c = rng.integers(0, 180), rng.integers(0, 400)
        img[r:r + 40, c:c + 40] = rng.integers(0, 255, size=3)
    img += rng.integers(-4, 5, size=img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def bench_lag(kind: str, root: Path, duration: float, embedder: MiniLMEmbedder) -> dict:
    rng = np.random.default_rng(1)
    frames = [camera_like(rng) for _ in range(3)]
    if kind == "none":
        return {"backend": "no writes", **asyncio.run(lag_window(None, duration, frames))}
    path = root / f"lag-{kind}"
    backend = {"chroma": "chroma", "server": "server", "numpy": "numpy"}[kind]
    mem = ContextualMemory.open(path, backend=backend, embedder=embedder)
    docs = corpus(1000, rng)
    mem.bulk_load(docs, embedder.embed([f"{', '.join(t)}: {x}" for t, x in docs[:1000]]))
    embedder.embed(["warm up"])
    try:
        return {"backend": kind, **asyncio.run(lag_window(mem, duration, frames))}
    finally:
        mem.close()


def table(rows: list[dict]) -> None:
    if not rows:
        return
    keys = list(rows[0])
    print(" | ".join(keys))
    for r in rows:
        print(" | ".join(str(r.get(k)) for k in keys))
    print()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--backends", nargs="+", default=["numpy", "ephemeral", "chroma", "http"])
    ap.add_argument("--max-chroma", type=int, default=100000, help="largest size for the chroma backends")
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--lag-seconds", type=float, default=8.0)
    ap.add_argument("--no-lag", action="store_true")
    ap.add_argument("--no-query", action="store_true")
    args = ap.parse_args()
    from hime.memory import chroma

    with tempfile.TemporaryDirectory(prefix="hime-bench-") as tmp:
        root = Path(tmp)
        if not args.no_query:
            server = chroma.start_server(root / "server") if "http" in args.backends else None
            rows = []
            try:
                for n in args.sizes:
                    for kind in args.backends:
                        if kind != "numpy" and n > args.max_chroma:
                            continue
                        rows.append(bench_queries(kind, n, root, server, args.repeats))
                        print(json.dumps(rows[-1]), flush=True)
            finally:
                if server:
                    chroma.stop_server(server[0])
            print("\nquery latency (ms), k=5, hashing query embedder")
            table(rows)
            m = MiniLMEmbedder()
            m.embed(["warm"])
            ts = []
            for q in QUERIES * 10:
                t = time.perf_counter()
                m.embed([q])
                ts.append((time.perf_counter() - t) * 1e3)
            print(f"MiniLM query embedding: p50 {pct(ts, 50):.2f} ms, p99 {pct(ts, 99):.2f} ms\n")
        if not args.no_lag:
            emb = MiniLMEmbedder()
            lag_rows = [bench_lag(kind, root, args.lag_seconds, emb) for kind in ["none", "chroma", "server", "numpy"]]
            for r in lag_rows:
                r["p99_ratio_vs_bare"] = round(r["loop_p99_ms"] / max(r["bare_p99_ms"], 1e-3), 2)
            print(f"event-loop lag (ms) with a {TICK_S * 1e3:g} ms ticker; a Planner turn writes 10 records "
                  "(MiniLM, 3 keyframes) every 0.5 s; bare = a separate process in the same window")
            table(lag_rows)


if __name__ == "__main__":
    main()
