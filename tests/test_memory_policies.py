"""Policies as pure functions: eviction order and what a prompt shows per modality."""

from __future__ import annotations

import pytest

from hime.memory import present
from hime.memory.policies import ALLOWED_OPS, check_policy, evictions
from hime.schema import MemoryRecord


def rec(i: int, *, step: int = 0, past: bool = False) -> MemoryRecord:
    return MemoryRecord(id=i, tags=["past"] if past else [f"t{i}"], text=f"fact {i}", image=f"/f/{i}.png",
                        updated_step=step)


def test_present_modalities() -> None:
    r = rec(1)
    assert present(r, "mixed") is r
    t = present(r, "text_only")
    assert t.image is None and t.text == "fact 1" and t.tags == ["t1"]
    i = present(r, "image_only")
    assert i.text == "" and i.image == "/f/1.png" and i.tags == ["t1"]
    assert r.image == "/f/1.png" and r.text == "fact 1"  # the stored record is untouched
    with pytest.raises(ValueError):
        present(r, "audio_only")  # type: ignore[arg-type]


def test_eviction_orders() -> None:
    live = {i: rec(i, step=s) for i, s in [(1, 9), (2, 1), (3, 5), (4, 2)]}
    assert evictions("fifo", 2, live) == [1, 2]
    assert evictions("limited_active", 2, live) == [2, 4]  # least recently updated
    live[3] = rec(3, step=5, past=True)
    assert evictions("limited_active", 3, live) == [3]  # past before anything current
    assert evictions("limited_active", 3, live, touched=[3]) == [2]  # this batch's writes go last
    assert evictions("active", 1, live) == [] and evictions("fifo", 8, live) == []


def test_policy_table_and_budget_check() -> None:
    assert ALLOWED_OPS["append_only"] == ALLOWED_OPS["fifo"] == {"QUERY", "CREATE"}
    assert ALLOWED_OPS["limited_active"] == ALLOWED_OPS["active"]
    for bad, budget in [("fifo", None), ("limited_active", 0), ("lru", 8)]:
        with pytest.raises(ValueError):
            check_policy(bad, budget)
