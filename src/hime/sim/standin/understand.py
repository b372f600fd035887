"""Reading the request's words: which prompt it is, the subtasks, the plan, the query results.

Everything here works on text the prompts of `hime.vlm.prompts` produce, plus the public names of
`hime.sim.catalog`, with tolerant patterns (case, articles, "into"/"onto"), because the stand-in
must read what a real runtime sends and what it wrote itself in earlier turns.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

from hime.schema import MemoryRecord, PlanItem, PlanList
from hime.sim import catalog
from hime.vlm import prompts as P
from hime.vlm.protocol import clean_subtask_text

Kind = Literal["sentry", "planner_turn1", "planner_turn2", "planner_single", "transient", "flat", "unknown"]

OBJECT_NAMES = sorted(catalog.OBJECTS, key=len, reverse=True)
PLACE_NAMES = sorted(catalog.PLACES, key=len, reverse=True)
_NUMBER_WORDS = {"one": 1, "two": 2, "three": 3, "four": 4, "five": 5, "six": 6, "a": 1, "an": 1,
                 "single": 1, "double": 2, "twice": 2}  # fmt: skip


def norm(text: str) -> str:
    """Lower case, underscores as spaces, single spaces: tags `left_box` and text "Left Box" meet."""
    return " ".join(re.sub(r"[_\-]", " ", text.lower()).split())


def number(word: str) -> int | None:
    word = word.lower()
    if word.isdigit():
        return int(word)
    return _NUMBER_WORDS.get(word)


def find_objects(text: str) -> list[str]:
    """Catalog object names in the text, in order of appearance (longest names win overlaps)."""
    return _find(norm(text), OBJECT_NAMES)


def find_places(text: str) -> list[str]:
    return _find(norm(text), PLACE_NAMES)


def _find(text: str, names: list[str]) -> list[str]:
    hits: list[tuple[int, str]] = []
    taken: list[tuple[int, int]] = []
    for name in names:
        for m in re.finditer(rf"\b{re.escape(name)}s?\b", text):
            span = (m.start(), m.end())
            if any(a < span[1] and span[0] < b for a, b in taken):
                continue
            taken.append(span)
            hits.append((m.start(), name))
    return [n for _, n in sorted(hits)]


def colour_of(obj: str) -> str:
    """The colour word of an object's name ("red block" -> "red"); ingredients are their own colour."""
    return obj.split()[0] if " " in obj else obj


def place_kind(place: str) -> str:
    p = catalog.PLACES.get(place)
    return p.kind if p is not None else "spot"


# --------------------------------------------------------------------------------------------
# subtasks


@dataclass(frozen=True)
class Subtask:
    verb: Literal["inspect", "pick", "reset"]
    obj: str | None = None
    src: str | None = None
    dst: str | None = None
    place: str | None = None

    def render(self) -> str:
        if self.verb == "inspect":
            return f"inspect {self.place}"
        if self.verb == "reset":
            return "reset"
        return f"pick up {self.obj} from {self.src} and place it to {self.dst}"


_PICK_RE = re.compile(
    r"pick\s+(?:up\s+)?(?:the\s+|a\s+|an\s+)?(?P<obj>.+?)\s+(?:from|off|out of)\s+(?:the\s+)?(?P<src>.+?)"
    r"\s+and\s+(?:place|put|drop|move)\s+(?:it\s+)?(?:to|into|in|onto|on|inside)\s+(?:the\s+)?(?P<dst>.+)$",
    re.I,
)
_INSPECT_RE = re.compile(r"^(?:inspect|look (?:into|at)|check)\s+(?:the\s+)?(?P<place>.+)$", re.I)


def parse_subtask(text: str | None) -> Subtask | None:
    """The subtask grammar of the brief; None when the text is not one of its forms."""
    if not text:
        return None
    bare = norm(clean_subtask_text(text)[0]).rstrip(".")
    if bare in ("reset", "reset arm", "go home", "return home") or bare.startswith("reset "):
        return Subtask("reset")
    if m := _INSPECT_RE.match(bare):
        places = find_places(m.group("place"))
        return Subtask("inspect", place=places[0]) if places else None
    if m := _PICK_RE.search(bare):
        objs = find_objects(m.group("obj"))
        src = find_places(m.group("src"))
        dst = find_places(m.group("dst"))
        if objs and dst:
            return Subtask("pick", obj=objs[0], src=src[0] if src else "table", dst=dst[0])
    return None


# --------------------------------------------------------------------------------------------
# which prompt


def classify(system: str, first_user: str, last_user: str) -> Kind:
    """Which of our prompts this is, from the headings the prompt templates write."""
    if P.SENTRY_MARKER in system:
        return "sentry"
    if P.FLAT_MARKER in system:
        return "flat"
    if P.TRANSIENT_MARKER in system:
        return "transient"
    if P.PLANNER_MARKER in system:
        if P.SINGLE_MARKER in system:
            return "planner_single"
        if P.TURN2_HEADING in last_user:
            return "planner_turn2"
        return "planner_turn1"
    return "unknown"


def section(text: str, label: str) -> str:
    """The block after `label` up to the next blank line."""
    i = text.find(label)
    if i < 0:
        return ""
    rest = text[i + len(label):].lstrip("\n")
    end = rest.find("\n\n")
    return (rest if end < 0 else rest[:end]).strip()


def instruction_of(text: str) -> str:
    return section(text, P.INSTRUCTION_LABEL)


def user_messages_of(text: str) -> list[str]:
    block = section(text, P.USER_MESSAGES_LABEL)
    if not block or block == P.NO_MESSAGES:
        return []
    out = []
    for line in block.splitlines():
        line = line.strip().lstrip("-").strip().strip('"').strip()
        if line:
            out.append(line)
    return out


_PLAN_LINE = re.compile(r"^\s*\[(done|current|pending)\]\s*(.+)$", re.I)


def plan_of(text: str) -> PlanList:
    block = section(text, P.PLAN_LABEL)
    items = []
    for line in block.splitlines():
        if m := _PLAN_LINE.match(line):
            body, note = clean_subtask_text(m.group(2))
            items.append(PlanItem(status=m.group(1).lower(), text=body, note=note))  # type: ignore[arg-type]
    return PlanList(items=items)


def subtask_of_sentry(text: str) -> str:
    for line in text.splitlines():
        if line.strip().startswith(P.SUBTASK_LABEL):
            return line.strip()[len(P.SUBTASK_LABEL):].strip()
    return ""


def transient_subtask_of(text: str) -> str | None:
    m = re.search(r"SUBTASK BEING EXECUTED:\s*(.+)", text)
    if not m or m.group(1).strip() == "(none yet)":
        return None
    return m.group(1).strip()


_STEP_RE = re.compile(r"CURRENT TIME: step (\d+)")


def step_of(text: str) -> int:
    m = _STEP_RE.search(text)
    return int(m.group(1)) if m else 0


_QUERY_RE = re.compile(r'^Query \d+: "(.*)" -> \d+ record', re.M)
_RECORD_RE = re.compile(r"^\s*- id (\d+) \| tags: (.*?)(?: \| text: (.*?))?(?: \| image: (IMG#\d+))?\s*$")


@dataclass
class Retrieved:
    record: MemoryRecord
    image_ref: str | None


def query_results_of(text: str) -> tuple[list[str], dict[int, Retrieved]]:
    """The turn-2 query results: the queries asked and the records returned (deduplicated by id)."""
    queries = _QUERY_RE.findall(text)
    records: dict[int, Retrieved] = {}
    for line in text.splitlines():
        if m := _RECORD_RE.match(line):
            rid = int(m.group(1))
            tags = [t.strip() for t in m.group(2).split(",") if t.strip() and t.strip() != "-"]
            rec = MemoryRecord(id=rid, tags=tags, text=(m.group(3) or "").strip())
            records.setdefault(rid, Retrieved(rec, m.group(4)))
    return queries, records
