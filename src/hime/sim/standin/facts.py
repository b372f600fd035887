"""Facts the stand-in keeps in memory records, and how it reads them back.

The stand-in writes records in a plain phrasing ("The left box contains the red block.") with
tags a later query finds (`left_box`, `recipe`, `original_layout`, `user`), and reads any
record by keywords, so it also reads records a real model wrote in similar words. A record
shown without its text (image-only memory) is read from its tags and, where tags cannot carry
the fact (a recipe's counts), from its image.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Literal

from hime.schema import MemoryRecord
from hime.sim.standin.eyes import View
from hime.sim.standin.understand import find_objects, find_places, norm, place_kind

FactKind = Literal["box", "layout", "recipe", "progress", "pref", "table"]

BOX_TAG = "contents"
LAYOUT_TAG = "original_layout"
TABLE_TAG = "table_objects"
RECIPE_TAG = "recipe"
PROGRESS_TAG = "progress"
USER_TAG = "user"
PAST_TAG = "past"


def tag(name: str) -> str:
    return "_".join(name.lower().split())


@dataclass
class Fact:
    kind: FactKind
    key: str
    """What the fact is about: a box, a toy, "recipe", "bowl", a preference's text."""
    value: Any
    record_id: int | None = None
    frame: int | None = None
    """1-based index of the request frame that shows it (for CREATE's image_path)."""
    past: bool = False

    def same(self, other: Fact) -> bool:
        return self.kind == other.kind and self.key == other.key and _canon(self.value) == _canon(other.value)


def _canon(value: Any) -> Any:
    if isinstance(value, dict):
        return tuple(sorted((k, v) for k, v in value.items() if v))
    if isinstance(value, list | tuple):
        return tuple(sorted(value))
    return norm(str(value))


def _and(items: list[str]) -> str:
    named = [f"the {x}" for x in items]
    return named[0] if len(named) == 1 else ", ".join(named[:-1]) + " and " + named[-1]


def counts_text(counts: dict[str, int]) -> str:
    return ", ".join(f"{n} {k}" for k, n in counts.items() if n) or "nothing"


def render(fact: Fact) -> tuple[list[str], str]:
    """(tags, text) of the record that keeps this fact."""
    if fact.kind == "box":
        objs: list[str] = list(fact.value)
        text = f"The {fact.key} contains {_and(objs)}." if objs else f"The {fact.key} is empty."
        return [tag(fact.key), *[tag(o) for o in objs[:3]], BOX_TAG], text
    if fact.kind == "table":
        objs = list(fact.value)
        return (["table", TABLE_TAG, *[tag(o) for o in objs[:3]]],
                f"At the start the table held {_and(objs)} (outside the boxes).")
    if fact.kind == "layout":
        return ([tag(fact.key), tag(fact.value), LAYOUT_TAG],
                f"Originally the {fact.key} was on {fact.value} (before anything was moved).")
    if fact.kind == "recipe":
        return ([RECIPE_TAG, "recipe_card", "per_serving"],
                f"The recipe card asks, per serving: {counts_text(fact.value)}.")
    if fact.kind == "progress":
        total = sum(fact.value.values())
        return ([tag(fact.key), PROGRESS_TAG, "counting"],
                f"The {fact.key} now holds {counts_text(fact.value)} ({total} ingredient(s) put in so far).")
    objs = find_objects(fact.value)[:2]
    return [USER_TAG, "preference", *[tag(o) for o in objs]], f'User said: "{fact.value}"'


def past_version(record: MemoryRecord) -> tuple[list[str], str]:
    """The UPDATE that labels a record as past (the paper: state changed, keep the old as history)."""
    tags = [*[t for t in record.tags if t.lower() != PAST_TAG][:4], PAST_TAG]
    text = record.text if record.text.lower().startswith("(past)") else f"(past) {record.text}"
    return tags, text


_COUNT_RE = re.compile(r"(\d+)\s*(?:x\s*)?(tomato|cheese|lettuce|mushroom)e?s?\b", re.I)


def _counts(text: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for n, name in _COUNT_RE.findall(text):
        out[name.lower()] = out.get(name.lower(), 0) + int(n)
    return out


def read_record(record: MemoryRecord, view: View | None = None) -> Fact | None:
    """The fact a record states, from its text and tags (and its image for image-only memory)."""
    tags = [norm(t) for t in record.tags]
    text = record.text
    low = norm(text)
    words = " ".join(tags) + " " + low
    past = record.is_past
    rid = record.id
    if USER_TAG in tags or "preference" in tags or low.startswith("user said"):
        m = re.search(r'"(.+)"', text)
        return Fact("pref", norm(m.group(1) if m else text), m.group(1) if m else text, rid, past=past)
    if norm(TABLE_TAG) in tags or low.startswith("at the start the table held"):
        objs = find_objects(low or " ".join(tags))
        return Fact("table", "table", objs, rid, past=past) if objs else None
    if "recipe" in words:
        counts = _counts(text)
        if not counts and view is not None and view.recipe:
            counts = dict(view.recipe)
        return Fact("recipe", "recipe", counts, rid, past=past) if counts else None
    if PROGRESS_TAG in tags or re.search(r"\bbowl\b.*\bholds\b", low):
        return Fact("progress", "bowl", _counts(text), rid, past=past)
    if norm(LAYOUT_TAG) in tags or "originally" in low or "original" in low:
        objs = find_objects(words)
        places = [p for p in find_places(words) if place_kind(p) != "box"]
        if objs and places:
            return Fact("layout", objs[0], places[0], rid, past=past)
        return None
    boxes = [p for p in find_places(words) if place_kind(p) == "box"]
    if boxes and (BOX_TAG in tags or "contain" in low or "inside" in words or not low):
        box = boxes[0]
        objs = [o for o in find_objects(low or " ".join(tags))]
        if not objs and view is not None and view.wrist_kind == "box_interior":
            objs = list(view.wrist_objects)
        if "empty" in low and not objs:
            return Fact("box", box, [], rid, past=past)
        return Fact("box", box, objs, rid, past=past) if objs else None
    return None
