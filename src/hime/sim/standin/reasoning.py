"""Task understanding: from what the stand-in believes, the subtasks still to do, in order.

Each task family (object search, counting, rearrangement; recognised from the instruction's
words) lays out its whole canonical plan as `Step`s and marks each done from the plan history,
the facts it holds (memory records or frames) and what the frames show. What it does not know it
finds out (an inspection) or, when it cannot or already tried, guesses, as a careful model
would; so a method that lost a record or a frame plans worse, never better.
"""

from __future__ import annotations

import hashlib
import re
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

from hime.sim import catalog
from hime.sim.standin.understand import (
    Subtask,
    colour_of,
    find_objects,
    find_places,
    norm,
    number,
    parse_subtask,
    place_kind,
)

Family = Literal["object_search", "counting", "rearrangement", "unknown"]

BOXES = ("left box", "middle box", "right box")
INGREDIENTS = ("tomato", "cheese", "lettuce", "mushroom")
TOYS = tuple(n for n in catalog.OBJECTS if n not in INGREDIENTS)
SPOTS = tuple(p for p, v in catalog.PLACES.items() if v.kind == "spot" and p != "table")
INGREDIENT_PLATES = ("left plate", "middle plate", "right plate")
MAX_INSPECTIONS = 2
"""A place is inspected at most this often; after that its facts are guessed (bounded retries)."""


def family_of(instruction: str) -> Family:
    text = norm(instruction)
    if "recipe" in text or "serving" in text or "ingredient" in text:
        return "counting"
    if "restore" in text or "original" in text or "put everything back" in text or "storage box" in text:
        return "rearrangement"
    if "box" in text and ("inspect" in text or "hide" in text or "favourite" in text or "favorite" in text):
        return "object_search"
    return "unknown"


def vocabulary(family: Family) -> list[str] | None:
    """The object names perception should tell apart (toys and ingredients never share a task)."""
    if family == "counting":
        return list(INGREDIENTS)
    if family in ("object_search", "rearrangement"):
        return list(TOYS)
    return None


def stable_choice(options: list[str], *key: object) -> str:
    """A guess that stays the same for the same question within an episode (seeded by `key`)."""
    digest = hashlib.sha256("|".join(map(str, key)).encode()).digest()
    return options[int.from_bytes(digest[:4], "big") % len(options)]


@dataclass
class Beliefs:
    """Everything the stand-in believes for one answer, from the request only."""

    family: Family
    instruction: str
    messages: list[str]
    history: list[Subtask]
    """Subtasks done, in order (the plan's [done] lines, plus the current one if the frames show it done)."""
    seed: int = 0
    memoryless: bool = False
    """No plan history and no memory (transient): earlier steps of the canonical order are assumed done."""
    boxes: dict[str, list[str]] = field(default_factory=dict)
    """Box -> its contents (the inspected object first), as far as known."""
    layout: dict[str, str] = field(default_factory=dict)
    """Toy -> the spot it stood on before anything moved."""
    recipe: dict[str, int] | None = None
    bowl: dict[str, int] = field(default_factory=dict)
    """Ingredients put into the bowl so far, according to a memory record."""
    seen: dict[str, str] = field(default_factory=dict)
    """Object -> place, in the latest front view."""
    held: str | None = None
    current: Subtask | None = None
    """The subtask under way (not yet done), if any."""
    step: int = 0
    """The control step of the request (Planner prompts state it)."""
    table_start: list[str] | None = None
    """Object search: the toys lying outside the boxes before anything moved (as remembered)."""

    # ---- derived
    def inspections(self, place: str) -> int:
        return sum(1 for h in self.history if h.verb == "inspect" and h.place == place)

    def picks(self, obj: str, dst: str | None = None, src: str | None = None) -> int:
        return sum(1 for h in self.history if h.verb == "pick" and h.obj == obj
                   and (dst is None or h.dst == dst) and (src is None or h.src == src))

    def key(self) -> str:
        return f"{self.seed}|{norm(self.instruction)}"


@dataclass
class Step:
    sub: Subtask
    done: bool
    note: str | None = None
    evident: bool = False
    """Its completion shows in a frame (a toy no longer on its spot), so a planner without memory
    judges it from the frame, not from where it stands in the canonical order."""


# --------------------------------------------------------------------------------------------
# object search


_FAV_PATTERNS: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("where_put", re.compile(r"(?:inside|in) the box (?:where|into which|in which) you (?:put|place|placed|drop) the (.+?)(?:[.,;]|$)")),
    ("same_box_as", re.compile(r"(?:sharing|shares|share) (?:a|the) box with the (.+?)(?:[.,;]|$)")),
    ("same_box_as", re.compile(r"(?:in|into|inside) the same box as the (.+?)(?:[.,;]|$)")),
    ("in_box", re.compile(r"(?:favou?rite|likes?)\b.*?(?:inside|in) the (left box|middle box|right box)")),
    ("same_colour", re.compile(r"same colou?r as the (.+?)(?:[.,;]|$)")),
    ("named", re.compile(r"favou?rite (?:object|toy|thing) is the (.+?)(?:[.,;]|$)")),
)


def preference_sentence(instruction: str) -> str | None:
    """The instruction's sentence that states a preference (kept in memory as the user's words)."""
    for sentence in re.split(r"(?<=[.!?])\s+", instruction.strip()):
        if re.search(r"favou?rite|prefer|likes?\b|instead|except|should go", sentence, re.I):
            return sentence.strip()
    return None


_NEW_ROUND_RE = re.compile(r"\b(?:new round|start(?:s|ing)? over|(?:changed|rearranged|reset) (?:what is in|the contents of|everything))\b")


def new_round(messages: list[str]) -> bool:
    """Has the user said the scene was changed wholesale ("A new round starts: I have changed what
    is in the boxes and on the table.")? Then what memory says about the world is history."""
    return any(_NEW_ROUND_RE.search(norm(m)) for m in messages)


def human_additions(messages: list[str]) -> list[tuple[str, str]]:
    """("I just put a purple block into the middle box.") -> [(object, box)]."""
    out = []
    for m in messages:
        low = norm(m)
        mm = re.search(r"\b(?:put|placed|dropped|added|moved)\b(.*?)\b(?:into|in|inside|to)\b(.*)", low)
        if not mm:
            continue
        objs = find_objects(mm.group(1))
        boxes = [p for p in find_places(mm.group(2)) if place_kind(p) == "box"]
        if objs and boxes:
            out.append((objs[0], boxes[0]))
    return out


def table_objects(b: Beliefs) -> list[str]:
    """The toys to sort: those remembered on the table at the start, else those the front view
    shows outside the (opaque) boxes now, plus any this plan took or is taking off the table."""
    moved = [h.obj for h in b.history if h.verb == "pick" and h.src == "table" and h.obj]
    cur = b.current
    if cur is not None and cur.verb == "pick" and cur.src == "table" and cur.dst in BOXES and cur.obj:
        moved.append(cur.obj)
    if b.table_start is not None:
        return list(dict.fromkeys([*b.table_start, *moved]))
    to_plate = {h.obj for h in b.history if h.verb == "pick" and h.dst == "plate"}
    on_table = [o for o, p in b.seen.items() if o in TOYS and place_kind(p) != "box" and o not in to_plate]
    return list(dict.fromkeys(sorted(on_table) + moved))


def box_of(b: Beliefs, obj: str) -> str | None:
    for box, contents in b.boxes.items():
        if obj in contents:
            return box
    return None


def sort_target(b: Beliefs, obj: str) -> tuple[str, bool]:
    """(box, known): the box holding an object of the same colour, or a guess among the unknown ones."""
    for h in b.history:
        if h.verb == "pick" and h.obj == obj and h.dst in BOXES:
            return h.dst, True
    colour = colour_of(obj)
    for box in BOXES:
        if any(colour_of(o) == colour for o in b.boxes.get(box, [])):
            return box, True
    unknown = [x for x in BOXES if x not in b.boxes] or list(BOXES)
    return stable_choice(unknown, b.key(), "sort", obj), False


def favourite(b: Beliefs, targets: dict[str, str]) -> tuple[str | None, str | None]:
    """(object, box it is in) that the preference names, or (None, None) when it cannot be told."""
    text = norm(b.instruction)
    for kind, pattern in _FAV_PATTERNS:
        m = pattern.search(text)
        if not m:
            continue
        if kind in ("where_put", "same_box_as"):
            objs = find_objects(m.group(1))
            if not objs:
                continue
            anchor = objs[0]
            box = targets.get(anchor) if kind == "where_put" else box_of(b, anchor)
            if box is None:
                return None, None
            return _resident(b, box, exclude={*targets, anchor}), box
        if kind == "in_box":
            return _resident(b, m.group(1), exclude=set(targets)), m.group(1)
        objs = find_objects(m.group(1))
        if not objs:
            continue
        if kind == "same_colour":
            colour = colour_of(objs[0])
            for box, contents in b.boxes.items():
                for o in contents:
                    if colour_of(o) == colour and o != objs[0]:
                        return o, box
            return None, None
        return objs[0], box_of(b, objs[0])
    return None, None


def _resident(b: Beliefs, box: str, exclude: set[str]) -> str | None:
    """What is inside `box` besides the objects this task put there: the most recent arrival wins
    (a human's addition replaces what was there as "whatever is inside")."""
    contents = [o for o in b.boxes.get(box, []) if o not in exclude]
    return contents[-1] if contents else None


def plan_object_search(b: Beliefs) -> list[Step]:
    steps: list[Step] = []
    for box in BOXES:
        known = box in b.boxes
        steps.append(Step(Subtask("inspect", place=box), known or b.inspections(box) >= MAX_INSPECTIONS))
    unsure = "not known yet" if not all(s.done for s in steps) else "guess"
    targets: dict[str, str] = {}
    for obj in table_objects(b):
        box, known = sort_target(b, obj)
        targets[obj] = box
        done = b.picks(obj, src="table") > 0 or (b.memoryless and b.seen.get(obj) is None and b.held != obj)
        steps.append(Step(Subtask("pick", obj=obj, src="table", dst=box), done, None if known else unsure,
                          evident=True))
    delivered = [h for h in b.history if h.verb == "pick" and h.dst == "plate"]
    if delivered:  # the favourite was brought: its box has changed since, so do not re-derive it
        steps.append(Step(delivered[-1], True))
        return steps
    fav, box = favourite(b, targets)
    note = None
    if fav is None and box is not None and not b.memoryless:
        # the box the preference points at holds nothing else yet: wait for the scene to change
        # never done: the task is not over while the answer is awaited (the user's word ends it)
        steps.append(Step(Subtask("reset"), False, "wait: the favourite is not known yet"))
        return steps
    if fav is None or box is None:
        candidates = [o for c in b.boxes.values() for o in c if o not in targets] or \
            [o for o in TOYS if o not in targets and o not in b.seen]
        fav = stable_choice(sorted(candidates), b.key(), "fav")
        box = box_of(b, fav) or stable_choice(list(BOXES), b.key(), "favbox")
        note = unsure
    done = b.picks(fav, dst="plate") > 0 or b.seen.get(fav) == "plate"
    where = b.seen.get(fav)
    if where is not None and place_kind(where) != "box" and where != "plate" and b.held != fav:
        box = where  # it lies outside its box now (dropped?): fetch it from where it is seen
    steps.append(Step(Subtask("pick", obj=fav, src=box, dst="plate"), done, note, evident=True))
    return steps


# --------------------------------------------------------------------------------------------
# counting


def servings_of(b: Beliefs) -> int:
    m = re.search(r"for (\w+) servings?", norm(b.instruction))
    servings = (number(m.group(1)) if m else None) or 1
    for msg in b.messages:
        low = norm(msg)
        if mm := re.search(r"(\w+) more servings?", low):
            servings += number(mm.group(1)) or 1
        elif mm := re.search(r"(?:make it|make|for) (\w+) servings?", low):
            servings = number(mm.group(1)) or servings
        elif mm := re.search(r"(\w+) (?:fewer|less) servings?", low):
            servings = max(1, servings - (number(mm.group(1)) or 1))
    return servings


def substitutions(messages: list[str]) -> list[tuple[str, str | None]]:
    """[(dropped ingredient, replacement or None)] from the user's preference changes, in order."""
    out: list[tuple[str, str | None]] = []
    for msg in messages:
        low = norm(msg)
        if m := re.search(r"use (\w+) instead of (\w+)", low):
            a, b = m.group(2), m.group(1)
        elif m := re.search(r"(?:replace|swap) (\w+) (?:with|for|by) (\w+)", low):
            a, b = m.group(1), m.group(2)
        elif m := re.search(r"(?:don't|do not|no longer|dont) (?:like|want) (\w+)", low):
            a, b = m.group(1), None
        else:
            continue
        a = a.rstrip("s") if a.rstrip("s") in INGREDIENTS else a
        b = b.rstrip("s") if b and b.rstrip("s") in INGREDIENTS else b
        if a in INGREDIENTS and (b is None or b in INGREDIENTS):
            out.append((a, b))
    return out


def needed_counts(b: Beliefs, recipe: dict[str, int], done: Counter[str]) -> dict[str, int]:
    """Total of each ingredient the bowl must end with; a substitution changes only what is left."""
    servings = servings_of(b)
    need = {k: v * servings for k, v in recipe.items() if v > 0}
    for a, rep in substitutions(b.messages):
        if a not in need:
            continue
        left = max(need[a] - done[a], 0)
        need[a] = min(need[a], done[a])
        if rep is not None:
            need[rep] = need.get(rep, 0) + left
    return need


def guessed_recipe(b: Beliefs) -> dict[str, int]:
    present = sorted({o for o, p in b.seen.items() if o in INGREDIENTS}) or list(INGREDIENTS[:3])
    return {k: 1 + int(stable_choice(["0", "1"], b.key(), "recipe", k)) for k in present}


def plate_of(b: Beliefs, ing: str) -> str:
    place = b.seen.get(ing)
    if place and place_kind(place) == "plate":
        return place
    # Not in view now (the arm hides it, or its plate is running out): where this plan took it
    # from before is where it lies (the plate under the current pick only if that one worked).
    for h in reversed(b.history):
        if h.verb == "pick" and h.obj == ing and h.src and place_kind(h.src) == "plate":
            return h.src
    # Not seen on a plate: guess, and guess again on a later call (a wrong guess gets the
    # policy nowhere, and the fallback trigger brings the Planner back).
    return stable_choice(list(INGREDIENT_PLATES), b.key(), "plate", ing, b.step // 100)


def plan_counting(b: Beliefs) -> list[Step]:
    card = "recipe card"
    known = b.recipe is not None
    gave_up = b.inspections(card) >= MAX_INSPECTIONS or b.memoryless
    steps = [Step(Subtask("inspect", place=card), known or (gave_up and not b.memoryless))]
    if not known and not gave_up:
        return steps
    recipe = b.recipe if b.recipe is not None else guessed_recipe(b)
    done: Counter[str] = Counter()
    for h in b.history:
        if h.verb == "pick" and h.dst == "bowl" and h.obj:
            done[h.obj] += 1
    for k, v in b.bowl.items():
        done[k] = max(done[k], v)
    for ing, n in needed_counts(b, recipe, done).items():
        src = plate_of(b, ing)
        known = b.seen.get(ing) == src or any(h.verb == "pick" and h.obj == ing and h.src == src for h in b.history)
        note = None if known else "plate not seen: guess"
        for k in range(n):
            steps.append(Step(Subtask("pick", obj=ing, src=src, dst="bowl"), k < done[ing], note))
    return steps


# --------------------------------------------------------------------------------------------
# rearrangement


def exception_of(instruction: str) -> tuple[str, str] | None:
    """("...except that the blue ball should go on the plate instead") -> (object, place)."""
    m = re.search(r"except (?:that )?(?:for )?the (.+?) (?:should|must|goes|which should) (?:go |be put |be placed )?"
                  r"(?:on|onto|to|into|in) the (.+?)(?: instead)?(?:[.,;]|$)", norm(instruction))
    if not m:
        return None
    objs, places = find_objects(m.group(1)), find_places(m.group(2))
    return (objs[0], places[0]) if objs and places else None


def restore_requested(b: Beliefs) -> bool:
    """Restoring waits for the user's word when the instruction says so ("when I ask")."""
    if any(re.search(r"\b(?:put|bring|move|place|restore)\b.*\bback\b|\brestore\b", norm(m)) for m in b.messages):
        return True
    return not re.search(r"when i (?:ask|tell|say)|wait (?:until|for)|once i (?:ask|tell|say)|after i (?:ask|tell|say)",
                         norm(b.instruction))


def plan_rearrangement(b: Beliefs) -> list[Step]:
    storage = "storage box"
    toys = list(dict.fromkeys(
        sorted(b.layout, key=lambda t: b.layout[t])
        + sorted(o for o, p in b.seen.items() if o in TOYS and place_kind(p) == "spot")
        + [h.obj for h in b.history if h.verb == "pick" and h.obj]
        + [o for o in b.boxes.get(storage, []) if o in TOYS]
    ))
    steps: list[Step] = []
    for toy in toys:
        src = b.layout.get(toy) or b.seen.get(toy) or "table"
        done = b.picks(toy, dst=storage) > 0 or (b.memoryless and b.seen.get(toy) is None and b.held != toy)
        steps.append(Step(Subtask("pick", obj=toy, src=src, dst=storage), done, evident=True))
    if not restore_requested(b):
        if all(s.done for s in steps):  # not done until the user asks: the task is not over
            steps.append(Step(Subtask("reset"), False, "wait for the user to ask to put everything back"))
        return steps
    if not toys:  # asked to put things back, but which? look into the box they went to
        return [Step(Subtask("inspect", place=storage), False, "see which toys are in it")]
    exception = exception_of(b.instruction)
    free = [s for s in SPOTS if s not in b.layout.values()]
    for toy in toys:
        if exception and exception[0] == toy:
            target, note = exception[1], None
        elif b.layout.get(toy) in SPOTS:
            target, note = b.layout[toy], None
        else:
            target = stable_choice(free or list(SPOTS), b.key(), "restore", toy)
            free = [s for s in free if s != target]
            note = "original spot not remembered: guess"
        done = b.picks(toy, src=storage) > 0 or (b.seen.get(toy) == target and b.held != toy)
        steps.append(Step(Subtask("pick", obj=toy, src=storage, dst=target), done, note, evident=True))
    return steps


def plan_steps(b: Beliefs) -> list[Step]:
    if b.family == "object_search":
        return plan_object_search(b)
    if b.family == "counting":
        return plan_counting(b)
    if b.family == "rearrangement":
        return plan_rearrangement(b)
    return []


def literal_steps(instruction: str) -> list[Subtask]:
    """Subtasks written out in an instruction of no known family ("Inspect the left box, then ...")."""
    clauses = re.split(r"[.;!?]\s*|,?\s+then\s+|,\s*and\s+finally\s+", instruction, flags=re.I)
    return [s for s in (parse_subtask(c) for c in clauses if c.strip()) if s is not None]


def same_step(a: Subtask, b: Subtask) -> bool:
    """The same subtask up to a destination guess (a re-plan may have changed the guess)."""
    if a.verb != b.verb:
        return False
    if a.verb == "inspect":
        return a.place == b.place
    if a.verb == "pick":
        return a.obj == b.obj and (a.src == b.src or a.dst == b.dst)
    return True
