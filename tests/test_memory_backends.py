"""One behaviour suite, run against every backend: numpy (in memory and persisted), chromadb
Ephemeral, Persistent and Http (a real `chroma run` on 127.0.0.1)."""

from __future__ import annotations

import warnings
from collections.abc import Iterator

import pytest

from hime.errors import EmbeddingError
from hime.memory import ContextualMemory, InvalidMemoryOperation, MemoryWriteError
from hime.memory.contextual import document
from hime.schema import MemoryOperation
from memory_helpers import (
    BACKENDS,
    Factory,
    FailingEmbedder,
    chroma_server,  # noqa: F401 - module-scoped fixture used through make_factory
    frame,
    image_files,
    make_factory,
    snapshot,
)


@pytest.fixture(params=BACKENDS)
def factory(request: pytest.FixtureRequest, tmp_path) -> Iterator[Factory]:
    f = make_factory(request.param, tmp_path, request)
    yield f
    f.close()


def op(type_: str, **kw) -> MemoryOperation:
    return MemoryOperation(type=type_, **kw)


# -- CRUD, ids, history ---------------------------------------------------------------------


def test_crud_and_history(factory: Factory) -> None:
    mem = factory.open()
    a = mem.create(["left box"], "contains a red block", step=10, turn=1)
    b = mem.create(["recipe card"], "2 tomatoes per serving", step=11, turn=1)
    assert (a, b) == (1, 2) and len(mem) == 2
    rec = mem.update(a, text="contains a red block and a green cube", step=20, turn=2)
    assert rec.text.endswith("green cube") and rec.tags == ["left box"] and rec.updated_step == 20
    mem.delete(b, step=30, turn=3)
    assert mem.get(b) is None and len(mem) == 1 and [r.id for r in mem.records()] == [a]
    assert [(e.op, e.step, e.turn) for e in mem.history(a)] == [("CREATE", 10, 1), ("UPDATE", 20, 2)]
    assert [(e.op, e.turn) for e in mem.history(b)] == [("CREATE", 1), ("DELETE", 3)]
    assert all(r.id != b for r in mem.query("recipe card, tomatoes"))
    with pytest.raises(InvalidMemoryOperation):
        mem.update(b, text="resurrected")
    with pytest.raises(InvalidMemoryOperation):
        mem.delete(99)
    with pytest.raises(InvalidMemoryOperation):
        mem.create([], "  ")


def test_ids_never_reused_after_delete_and_reopen(factory: Factory) -> None:
    mem = factory.open()
    ids = [mem.create([f"t{i}"], f"fact {i}") for i in range(3)]
    mem.delete(ids[-1])  # the highest id: a counter derived from live ids would hand it out again
    assert mem.create(["t9"], "fact 9") == 4
    if factory.kind in {"numpy_persistent", "persistent", "http"}:
        before = snapshot(mem)
        mem = factory.reopen(mem)
        assert snapshot(mem) == before
        assert mem.create(["t10"], "fact 10") == 5
        assert mem.history(3)[-1].op == "DELETE"


# -- retrieval ------------------------------------------------------------------------------


def test_query_exact_fuzzy_text_and_ranking(factory: Factory) -> None:
    mem = factory.open()
    duck = mem.create(["toy_duck"], "the duck sits on spot 2")
    box = mem.create(["left box"], "contains a red block")
    mem.create(["right box"], "contains a blue ball")
    old = mem.create(["left box", "past"], "(past) the left box was empty")
    hits = mem.search("left box")
    assert [h.record.id for h in hits][:2] == [box, old]  # current before past
    assert {h.match for h in hits[:2]} == {"exact_tag"}
    assert mem.search("LEFT_BOX")[0].record.id == box  # case and underscores do not matter
    fuzzy = mem.search("duck toy")  # not a tag: must match the stored tag, not itself
    assert fuzzy[0].record.id == duck and fuzzy[0].match == "fuzzy_tag" and fuzzy[0].score < 1.0
    text = mem.search("blue ball")
    assert text[0].match == "text" and "blue ball" in text[0].record.text
    both = mem.query("left box, blue ball", k=5)
    assert len({r.id for r in both}) == len(both)  # deduplicated across terms
    assert mem.query("left box", k=1) == [mem.get(box)]
    assert [r.id for r in mem.query("red block", tags=["left box"])] == [box]  # tag-filtered text search
    assert mem.query("red block", tags=["right box"]) == []
    assert mem.query("   ") == [] and mem.query("anything", tags=["no such tag"]) == []


def test_self_match_regression(factory: Factory) -> None:
    """The prototype cached each query term as a tag before scanning the tag cache, so every
    term matched itself (cosine 1.0), fuzzy lookup never worked and phantom tags piled up."""
    mem = factory.open()
    duck = mem.create(["toy_duck"], "yellow rubber duck")
    mem.create(["left box"], "contains a red block")
    tags_before = dict(mem._tag_index)
    assert [h for h in mem.search("quantum") if h.match != "text"] == []
    assert mem.search("quantum") == []  # nothing shares a word with "quantum"
    hits = mem.search("duck toy")
    assert hits[0].record.id == duck and hits[0].match == "fuzzy_tag"
    assert mem._tag_index == tags_before
    assert set(mem._tag_vecs) == {"toy duck", "left box"}  # no "quantum", no "duck toy"


def test_past_records_rank_below_current(factory: Factory) -> None:
    mem = factory.open()
    past = mem.create(["middle box"], "previously held the green ball")
    cur = mem.create(["middle box"], "holds the yellow duck")
    assert [r.id for r in mem.query("middle box")] == [cur, past]
    mem.update(cur, tags=["middle box", "outdated"])
    new = mem.create(["middle box"], "holds the red block")
    assert [r.id for r in mem.query("middle box")] == [new, cur, past]  # past ones newest first


# -- failures leave memory unchanged --------------------------------------------------------


def test_embedding_failure_raises_and_changes_nothing(factory: Factory) -> None:
    emb = FailingEmbedder(poison="POISON")
    mem = factory.open(embedder=emb)
    a = mem.create(["left box"], "contains a red block")
    before, files = snapshot(mem), image_files(mem)
    with pytest.raises(EmbeddingError):
        mem.create(["x"], "POISON text", image=frame(3))
    ops = [op("CREATE", tags=["a"], text="fine one", image_index=1), op("UPDATE", id=a, text="changed"),
           op("CREATE", tags=["b"], text="POISON third"), op("DELETE", id=a)]
    with pytest.raises(EmbeddingError):
        mem.apply(ops, images=[frame(5)], step=3, turn=2)
    assert snapshot(mem) == before and image_files(mem) == files
    assert mem.create(["y"], "works again") == a + 1  # the failed batches took no id
    if factory.kind in {"numpy_persistent", "persistent", "http"}:
        after = snapshot(mem)
        assert snapshot(factory.reopen(mem)) == after


def test_store_failure_mid_batch_applies_nothing(factory: Factory, monkeypatch) -> None:
    mem = factory.open()
    a = mem.create(["left box"], "contains a red block")
    before, files = snapshot(mem), image_files(mem)

    def broken(rows):
        raise RuntimeError("disk full")

    monkeypatch.setattr(mem.backend, "write", broken)
    with pytest.raises(MemoryWriteError, match="disk full"):
        mem.apply([op("CREATE", tags=["n"], text="new", image_index=1), op("DELETE", id=a)],
                  images=[frame(9)], step=1, turn=1)
    assert snapshot(mem) == before and image_files(mem) == files
    monkeypatch.undo()
    if factory.kind in {"numpy_persistent", "persistent", "http"}:
        assert snapshot(factory.reopen(mem)) == before


def test_apply_batch_and_validation(factory: Factory) -> None:
    mem = factory.open()
    a = mem.create(["left box"], "contains a red block")
    b = mem.create(["right box"], "contains a blue ball")
    mem.delete(b)
    ops = [
        op("QUERY", query="left box"),
        op("CREATE", tags=["middle box"], text="contains a duck", image_index=2),
        op("UPDATE", id=a, text="(past) held a red block", tags=["left box", "past"]),
        op("UPDATE", id=b, text="x"),                       # deleted
        op("DELETE", id=42),                                # unknown
        op("CREATE", tags=[], text=""),                     # empty
        op("CREATE", tags=["t"], text="y", image_index=3),  # out of range
        op("DELETE", id=a),
        op("UPDATE", id=a, text="after delete"),            # deleted earlier in the batch
    ]
    valid, rejected = mem.validate(ops, n_images=2)
    assert [o.type for o in valid] == ["CREATE", "UPDATE", "DELETE"]
    reasons = [why for _, why in rejected]
    assert reasons[0] == f"record {b} was deleted" and reasons[1] == "record 42 does not exist"
    assert reasons[2] == "CREATE needs tags or text" and "outside 1..2" in reasons[3]
    assert reasons[4] == f"record {a} was deleted"
    with pytest.raises(InvalidMemoryOperation):
        mem.apply(ops, images=[frame(1), frame(2)], step=5, turn=4)
    assert len(mem) == 1  # nothing applied
    res = mem.apply(valid, images=[frame(1), frame(2)], step=5, turn=4)
    assert res.created == [3] and res.updated == [a] and res.deleted == [a] and list(res) == [3, a, a]
    rec = mem.get(3)
    assert rec is not None and rec.image is not None and rec.history[0].turn == 4
    assert (mem.load_image(rec) == frame(2)).all()


def test_update_cannot_empty_a_record(factory: Factory) -> None:
    mem = factory.open()
    bare = mem.create([], "text only")
    tagged = mem.create(["left box"], "")
    valid, rejected = mem.validate([op("UPDATE", id=bare, text="  "), op("UPDATE", id=tagged, text="now text")],
                                   n_images=0)
    assert [o.id for o in valid] == [tagged] and "neither tags nor text" in rejected[0][1]
    with pytest.raises(InvalidMemoryOperation):
        mem.update(bare, text="")
    assert mem.get(bare).text == "text only"


# -- images ---------------------------------------------------------------------------------


def test_image_refcount_on_delete(factory: Factory, tmp_path) -> None:
    mem = factory.open()
    shared = frame(42)
    a = mem.create(["left box"], "view A", image=shared)
    b = mem.create(["right box"], "same keyframe", image=shared)
    c = mem.create(["bowl"], "own keyframe", image=frame(7))
    assert mem.get(a).image == mem.get(b).image and len(image_files(mem)) == 2
    mem.delete(a)
    assert (mem.load_image(mem.get(b)) == shared).all()  # still used by b: kept
    mem.delete(b)
    assert len(image_files(mem)) == 1  # last user gone: removed
    mem.update(c, image=frame(8))
    assert len(image_files(mem)) == 1 and (mem.load_image(mem.get(c)) == frame(8)).all()
    outside = tmp_path / "user.png"
    from PIL import Image

    Image.fromarray(frame(100)).save(outside)
    d = mem.create(["plate"], "from a file", image=str(outside))
    mem.delete(d)
    assert outside.exists()  # a user's file is copied in, never deleted


# -- policies -------------------------------------------------------------------------------


def test_append_only_rejects_update_delete(factory: Factory) -> None:
    mem = factory.open(policy="append_only")
    a = mem.create(["x"], "one")
    valid, rejected = mem.validate([op("UPDATE", id=a, text="t"), op("DELETE", id=a), op("CREATE", text="two")],
                                   n_images=0)
    assert [o.type for o in valid] == ["CREATE"]
    assert all("not allowed by memory policy 'append_only'" in why for _, why in rejected)
    with pytest.raises(InvalidMemoryOperation):
        mem.delete(a)


def test_fifo_budget_evicts_oldest(factory: Factory) -> None:
    mem = factory.open(policy="fifo", budget=8)
    for i in range(8):
        mem.create([f"tag{i}"], f"fact {i}")
    res = mem.apply([op("CREATE", text="fact 8"), op("CREATE", text="fact 9")], images=[], step=9, turn=9)
    assert res.created == [9, 10] and res.evicted == [1, 2]
    assert [r.id for r in mem.records()] == list(range(3, 11))
    assert mem.history(1)[-1].op == "DELETE" and "evicted" in (mem.history(1)[-1].text or "")
    big = mem.apply([op("CREATE", text=f"burst {i}") for i in range(10)], images=[], step=10, turn=10)
    assert len(mem) == 8 and big.created == list(range(11, 21)) and mem.next_id == 21
    if factory.kind in {"numpy_persistent", "persistent", "http"}:
        mem = factory.reopen(mem)
        assert mem.next_id == 21 and len(mem) == 8  # ids created and evicted in one batch stay taken


def test_limited_active_evicts_past_then_least_recently_updated(factory: Factory) -> None:
    mem = factory.open(policy="limited_active", budget=3)
    a = mem.create(["a"], "fact a", step=1)
    b = mem.create(["b"], "fact b", step=2)
    c = mem.create(["c"], "fact c", step=3)
    mem.update(a, text="fact a, refreshed", step=4)          # a is now the most recently written
    res = mem.apply([op("CREATE", text="fact d")], images=[], step=5, turn=1)
    assert res.evicted == [b]                                  # least recently updated
    mem.update(a, tags=["a", "past"], text="(past) fact a", step=6)
    res = mem.apply([op("CREATE", text="fact e")], images=[], step=7, turn=2)
    assert res.evicted == [a]                                  # past first, though fresher than c
    assert {r.id for r in mem.records()} == {c, 4, 5}


def test_reopen_keeps_everything(factory: Factory) -> None:
    mem = factory.open()
    a = mem.create(["toy_duck", "spot 1"], "the duck starts on spot 1", image=frame(11), step=3, turn=1)
    mem.update(a, tags=["toy_duck", "spot 1", "past"], step=9, turn=2)
    mem.create(["empty tags test"], "")
    before = snapshot(mem)
    mem = factory.reopen(mem)
    assert snapshot(mem) == before
    assert mem.search("duck toy")[0].record.id == a  # tag vectors rebuilt from stored tags
    assert (mem.load_image(mem.get(a)) == frame(11)).all()


def test_cosine_space_and_dimension_guard(factory: Factory) -> None:
    mem = factory.open()
    mem.create(["x"], "short")
    mem.create(["y"], "a much longer sentence about short things and more words")
    hits = mem.search("short sentence")
    assert [h.match for h in hits] == ["text", "text"]
    for h in hits:  # scores are cosines (with chroma's default l2 they would come back as 2cos-1)
        q, d = mem.embedder.embed(["short sentence", document(h.record)])
        assert h.score == pytest.approx(float(q @ d), abs=1e-4)
    if factory.kind not in {"numpy", "numpy_persistent"}:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # "legacy" = no EF, by design
            assert mem.backend.col.configuration["hnsw"]["space"] == "cosine"
    if factory.kind in {"numpy_persistent", "persistent", "http"}:
        from hime.memory import HashingEmbedder

        mem.close()
        with pytest.raises(ValueError, match="not comparable"):
            factory.open(embedder=HashingEmbedder(dim=64))


def test_closed_memory_refuses(factory: Factory) -> None:
    mem = factory.open()
    mem.close()
    with pytest.raises(Exception, match="closed"):
        mem.create(["x"], "y")


def test_open_rejects_bad_arguments(tmp_path) -> None:
    with pytest.raises(ValueError, match="needs a budget"):
        ContextualMemory.open(backend="numpy", policy="fifo")
    with pytest.raises(ValueError, match="unknown memory backend"):
        ContextualMemory.open(backend="sqlite")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="host and port"):
        ContextualMemory.open(backend="http")


def test_concurrent_writers_and_readers(factory: Factory) -> None:
    """The runtime calls the memory from worker threads; validate runs lock-free on the loop."""
    import threading

    mem = factory.open()
    errors: list[BaseException] = []
    stop = threading.Event()

    def writer(w: int) -> None:
        try:
            for i in range(10):
                mem.create([f"writer {w}"], f"fact {i} of writer {w}")
        except BaseException as exc:
            errors.append(exc)

    def reader() -> None:
        try:
            while not stop.is_set():
                mem.query("fact of writer")
                mem.validate([op("DELETE", id=1)], n_images=0)
                mem.records()
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=writer, args=(w,)) for w in range(4)]
    readers = [threading.Thread(target=reader) for _ in range(2)]
    for t in threads + readers:
        t.start()
    for t in threads:
        t.join(timeout=60)
    stop.set()
    for t in readers:
        t.join(timeout=10)
    assert not errors, errors
    assert sorted(r.id for r in mem.records()) == list(range(1, 41))
    for w in range(4):
        exact = [h.record.id for h in mem.search(f"writer {w}", k=20) if h.match == "exact_tag"]
        assert len(exact) == 10 and all(mem.get(i).tags == [f"writer {w}"] for i in exact)
