"""The stand-in VLM's reasoning: answer a chat request as a careful model would, from it alone.

It recognises which of HiMe's prompts it got, reads the words (instruction, user messages, plan,
query results) and looks at the images (through `Eyes`), forms beliefs, and answers in that
prompt's wire format, rendered with `hime.vlm.protocol`'s canonical renderers so the project's
parsers read it back. It never sees the simulator: what a request does not carry, it does not
know. Randomness (the Sentry's misses) is seeded by the server seed and the request's content, so
the same request always gets the same answer.
"""

from __future__ import annotations

import random
import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from hime.schema import MemoryOperation, MemoryRecord, PlanItem, PlanList
from hime.sim.standin import facts as F
from hime.sim.standin import reasoning as R
from hime.sim.standin import understand as U
from hime.sim.standin.eyes import Eyes, LazyViews, View, judge
from hime.sim.standin.request import ChatRequest, LabelledImage, Turn
from hime.vlm import prompts as P
from hime.vlm.protocol import (
    render_flat_reply,
    render_planner_reply,
    render_sentry_reply,
    render_transient_reply,
)

DEFAULT_MISS_RATE = 0.3
"""Share of true completions the Sentry answers not_done (the paper's Sentry recall is low)."""

QUERY_TAGS: dict[R.Family, tuple[str, ...]] = {
    "object_search": ("left_box", "middle_box", "right_box", F.TABLE_TAG, F.USER_TAG),
    "counting": (F.RECIPE_TAG, "bowl", F.USER_TAG),
    "rearrangement": (F.LAYOUT_TAG, "storage_box", F.USER_TAG),
    "unknown": (F.USER_TAG,),
}


WORLD_FACTS: frozenset[F.FactKind] = frozenset({"box", "table", "layout", "recipe", "progress"})
"""What a new round makes out of date (the user's words are not: they still hold)."""


@dataclass
class Context:
    """The words of a planning request."""

    instruction: str
    messages: list[str]
    plan: PlanList
    family: R.Family

    step: int = 0

    @classmethod
    def read(cls, text: str) -> Context:
        instruction = U.instruction_of(text)
        return cls(instruction, U.user_messages_of(text), U.plan_of(text), R.family_of(instruction),
                   U.step_of(text))


@dataclass
class Thought:
    """Beliefs for one answer plus what this request newly showed (for memory writes)."""

    beliefs: R.Beliefs
    current: U.Subtask | None
    current_done: bool
    observed: list[F.Fact] = field(default_factory=list)
    memory: list[F.Fact] = field(default_factory=list)
    records: dict[int, MemoryRecord] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    stale: set[int] = field(default_factory=set)
    """Ids of current records about the world from before a new round: to be kept only as past."""


class Brain:
    def __init__(self, *, seed: int = 0, sentry_miss_rate: float = DEFAULT_MISS_RATE, eyes: Eyes | None = None) -> None:
        if not 0.0 <= sentry_miss_rate <= 1.0:
            raise ValueError(f"sentry_miss_rate must be in [0, 1], got {sentry_miss_rate}")
        self.seed = seed
        self.miss_rate = sentry_miss_rate
        self.eyes = eyes or Eyes()

    # ---------------------------------------------------------------------------------------
    def answer(self, req: ChatRequest) -> str:
        return self.respond(req)[1]

    def respond(self, req: ChatRequest) -> tuple[U.Kind, str]:
        """(which prompt it was, the reply text)."""
        users = [t for t in req.turns if t.role == "user"]
        asked = [t for t in users if not t.text.lstrip().startswith(P.RETRY_HEADING)] or users
        kind = U.classify(req.system, asked[0].text, asked[-1].text)
        rng = random.Random(f"{self.seed}|{req.digest}")
        if kind == "sentry":
            return kind, self.sentry(asked[-1], rng)
        if kind == "planner_turn1":
            return kind, self.turn1(asked[0])
        if kind == "planner_turn2":
            return kind, self.turn2(asked[0], asked[-1])
        if kind == "planner_single":
            return kind, self.single(asked[-1])
        if kind == "transient":
            return kind, self.transient(asked[-1], rng)
        if kind == "flat":
            return kind, self.flat(asked[-1])
        return kind, ("I am a stand-in model for HiMe's prompts (Sentry, Planner, transient, flat memory); "
                      "this request is none of them.")

    def _views(self, images: Sequence[LabelledImage], family: R.Family) -> list[View]:
        vocab = R.vocabulary(family)
        return [self.eyes.look(im.pixels, vocab) for im in images]

    # ---------------------------------------------------------------------------------------
    def sentry(self, turn: Turn, rng: random.Random) -> str:
        sub = U.parse_subtask(U.subtask_of_sentry(turn.text))
        family: R.Family = "counting" if sub is not None and sub.obj in R.INGREDIENTS else "object_search"
        if sub is not None and sub.place == "recipe card":
            family = "counting"
        pixels = [im.pixels for im in turn.images]
        done = judge(sub, LazyViews(self.eyes, pixels, R.vocabulary(family)), pixels)
        if done and rng.random() < self.miss_rate:
            done = False
        return render_sentry_reply(done)

    # ---------------------------------------------------------------------------------------
    def turn1(self, turn: Turn) -> str:
        ctx = Context.read(turn.text)
        tags = list(QUERY_TAGS[ctx.family])
        if ctx.family == "object_search" and (owner := _owner(ctx.instruction)):
            tags.append(owner)
        ops = [MemoryOperation(type="QUERY", query=t, reason=_query_reason(t)) for t in tags]
        summary = (f"Task: {_family_words(ctx.family)}. Before planning I recall what memory holds about "
                   + ", ".join(tags) + ".")
        return render_planner_reply(summary, ops, None)

    def turn2(self, first: Turn, last: Turn) -> str:
        ctx = Context.read(first.text)
        frames = [im for im in first.images if im.label.startswith("Frame")] or list(first.images)
        _, retrieved = U.query_results_of(last.text)
        by_ref = {im.label.split()[0]: im for im in last.images if im.label.startswith("IMG#")}
        records: list[tuple[MemoryRecord, View | None]] = []
        for r in retrieved.values():
            im = by_ref.get(r.image_ref or "")
            view = self.eyes.look(im.pixels, R.vocabulary(ctx.family)) if im is not None else None
            records.append((r.record, view))
        thought = self.think(ctx, frames, records)
        ops = self.memory_ops(thought, ctx)
        plan = self.plan(thought, ctx.plan)
        return render_planner_reply(self._summary(thought, plan, ops), ops, plan)

    def single(self, turn: Turn) -> str:
        ctx = Context.read(turn.text)
        thought = self.think(ctx, list(turn.images), [])
        plan = self.plan(thought, ctx.plan)
        return render_planner_reply(self._summary(thought, plan, []), [], plan)

    def transient(self, turn: Turn, rng: random.Random) -> str:
        instruction = U.instruction_of(turn.text)
        ctx = Context(instruction, U.user_messages_of(turn.text), PlanList(), R.family_of(instruction))
        current = U.transient_subtask_of(turn.text)
        if current:
            ctx.plan = PlanList(items=[PlanItem(status="current", text=current)])
        thought = self.think(ctx, list(turn.images[-1:]), [], memoryless=True)
        remaining = self.remaining(thought, rng)
        if not remaining:
            return render_transient_reply(current or "reset", True)
        return render_transient_reply(_line(remaining[0]), False)

    def flat(self, turn: Turn) -> str:
        ctx = Context.read(turn.text)
        keyframes = [im for im in turn.images if im.label.startswith("Keyframe")]
        recent = [im for im in turn.images if im.label.startswith("Recent")]
        thought = self.think(ctx, recent, [], keyframes=keyframes)
        remaining = self.remaining(thought)
        action = _line(remaining[0]) if remaining else "done"
        return render_flat_reply(action, self._nominate(recent, ctx, thought))

    # ---------------------------------------------------------------------------------------
    def think(
        self,
        ctx: Context,
        frames: Sequence[LabelledImage],
        records: Sequence[tuple[MemoryRecord, View | None]],
        *,
        memoryless: bool = False,
        keyframes: Sequence[LabelledImage] = (),
    ) -> Thought:
        """Beliefs from plan history, memory records and frames (frames are newest evidence)."""
        family = ctx.family
        views = self._views(frames, family)
        pixels = [im.pixels for im in frames]
        history = [s for s in (U.parse_subtask(i.text) for i in ctx.plan.items if i.status == "done") if s]
        item = ctx.plan.current
        current = U.parse_subtask(item.text) if item is not None else None
        twins = current is not None and current.verb == "pick" and \
            any(h.verb == "pick" and h.obj == current.obj and h.dst == current.dst for h in history)
        current_done = judge(current, views, pixels, recent=None, twins=twins) if current is not None else False
        if current_done and current is not None:
            history.append(current)
        b = R.Beliefs(family, ctx.instruction, list(ctx.messages), history, seed=self.seed, memoryless=memoryless,
                      current=None if current_done else current, step=ctx.step)
        thought = Thought(b, current, current_done)
        if current is not None:
            thought.notes.append(f"the frames show '{current.render()}' "
                                 + ("completed" if current_done else "not completed yet"))
        # memory
        for rec, view in records:
            thought.records[rec.id] = rec
            fact = F.read_record(rec, view)
            if fact is not None:
                thought.memory.append(fact)
        if R.new_round(ctx.messages) and not ctx.plan.items:
            # the round's first planning: the user changed the scene, so every remembered world
            # fact predates it (the plan history is empty, so nothing seen since is in memory yet)
            thought.stale = {f.record_id for f in thought.memory
                             if f.kind in WORLD_FACTS and not f.past and f.record_id is not None}
            if thought.stale:
                thought.notes.append("a new round began: what memory says about the scene is out of date, "
                                     "so I look again")
        for fact in thought.memory:
            if not fact.past and fact.record_id not in thought.stale:
                _absorb(b, fact)
        # what the user said earlier, as remembered (a runtime may pass only the latest messages)
        heard = {U.norm(m) for m in b.messages} | {U.norm(ctx.instruction)}
        for fact in thought.memory:
            if fact.kind == "pref" and not fact.past and fact.key not in heard \
                    and fact.key not in U.norm(ctx.instruction):
                b.messages.insert(0, str(fact.value))
                heard.add(fact.key)
        # keyframes (flat memory): attributable facts only
        kviews = self._views(keyframes, family)
        for view in kviews:
            for fact in _facts_in(view, None, family, history_empty=False, card_ok=True):
                _absorb(b, fact)
        # frames of this request
        untouched = not any(h.verb == "pick" for h in history)
        for i, view in enumerate(views, start=1):
            # the first half of a subtask's frames may still look into the previous place
            late = i > len(views) // 2
            for fact in _facts_in(view, current if late else None, family, history_empty=untouched):
                fact.frame = i
                thought.observed.append(fact)
        _merge_observed(b, thought.observed, current)
        if views:
            b.seen = dict(views[-1].front)
            b.held = views[-1].held
            if family == "counting":
                # Plates stay put: an ingredient the arm hides in the latest frame is where an
                # earlier frame of this request saw it on a plate.
                for v in reversed(views[:-1]):
                    for obj, place in v.front.items():
                        if U.place_kind(place) == "plate":
                            b.seen.setdefault(obj, place)
        _apply_history(b)
        for obj, box in R.human_additions(ctx.messages):
            if box in b.boxes and obj not in b.boxes[box] and R.box_of(b, obj) is None:
                b.boxes[box].append(obj)
        _apply_removals(b)
        return thought

    def remaining(self, thought: Thought, rng: random.Random | None = None) -> list[R.Step]:
        """The steps still to do, the next first.

        Without memory (transient) the current subtask is placed in the canonical order by its
        text alone; when it occurs several times (the third tomato?) the position is a guess.
        """
        b = thought.beliefs
        steps = R.plan_steps(b)
        current = thought.current
        if b.memoryless and current is not None:
            matches = [i for i, s in enumerate(steps) if R.same_step(s.sub, current)]
            idx = (rng or random.Random(0)).choice(matches) if matches else None
            if idx is not None:
                for s in steps[:idx]:
                    s.done = s.done or not s.evident
                steps[idx].done = steps[idx].done or thought.current_done
        todo = [s for s in steps if not s.done]
        if current is not None and not thought.current_done:
            keep = next((s for s in todo if R.same_step(s.sub, current)), None)
            if keep is not None and keep.note is None:  # keep going, unless it rested on a guess
                todo.remove(keep)
                todo.insert(0, R.Step(current, False, keep.note))
        return todo

    def plan(self, thought: Thought, old: PlanList) -> PlanList:
        done = [i.model_copy() for i in old.items if i.status == "done"]
        if not thought.current_done and thought.current is not None and thought.beliefs.family != "unknown":
            # the frames did not show it, but what it was for is known now (the recipe was read)
            steps = R.plan_steps(thought.beliefs)
            if any(s.done and R.same_step(s.sub, thought.current) for s in steps) and \
                    not any(not s.done and R.same_step(s.sub, thought.current) for s in steps):
                # A counting pick is done when it is seen done, never because enough of its kind
                # is in the bowl: then the user's change made it unneeded, and it is dropped (a
                # [done] line would be counted as one more in the bowl by every later turn).
                superseded = thought.beliefs.family == "counting" and thought.current.verb == "pick"
                thought.current_done = not superseded
        if thought.current_done and old.current is not None:
            done.append(PlanItem(status="done", text=old.current.text, note=old.current.note))
        if thought.beliefs.family == "unknown":  # no task family: follow the plan, or the instruction's steps
            rest = [i for i in old.items if i.status != "done"][1 if thought.current_done else 0:]
            todo = [(i.text, i.note) for i in rest]
            if not old.items:
                todo = [(s.render(), None) for s in R.literal_steps(thought.beliefs.instruction)] or \
                    [("reset", "the instruction names no subtask I can execute")]
        else:
            todo = [(s.sub.render(), s.note) for s in self.remaining(thought)]
        items = done + [PlanItem(status="current" if k == 0 else "pending", text=text, note=note)
                        for k, (text, note) in enumerate(todo)]
        return PlanList(items=items)

    # ---------------------------------------------------------------------------------------
    def memory_ops(self, thought: Thought, ctx: Context) -> list[MemoryOperation]:
        """CREATE what is newly known, UPDATE changed facts to past (then CREATE the new), DELETE duplicates."""
        b = thought.beliefs
        ops: list[MemoryOperation] = []
        live = [f for f in thought.memory
                if not f.past and f.record_id is not None and f.record_id not in thought.stale]
        frame_of = {(f.kind, f.key): f.frame for f in thought.observed}
        last_frame = max((f.frame or 0 for f in thought.observed), default=0) or None

        def create(fact: F.Fact, reason: str) -> None:
            tags, text = F.render(fact)
            ops.append(MemoryOperation(type="CREATE", tags=tags, text=text, image_index=fact.frame, reason=reason))

        for rid in sorted(thought.stale):
            tags, text = F.past_version(thought.records[rid])
            ops.append(MemoryOperation(type="UPDATE", id=rid, tags=tags, text=text,
                                       reason="a new round changed the scene: keep this as a past fact"))
        # duplicates among retrieved records
        kept: list[F.Fact] = []
        for fact in sorted(live, key=lambda f: f.record_id or 0):
            if any(k.same(fact) for k in kept):
                ops.append(MemoryOperation(type="DELETE", id=fact.record_id, reason="duplicate of an existing record"))
            else:
                kept.append(fact)
        mem = {(f.kind, f.key): [k for k in kept if (k.kind, k.key) == (f.kind, f.key)] for f in kept}

        def reconcile(kind: F.FactKind, key: str, value: object, reason_new: str, *, refine: bool = False) -> None:
            wanted = F.Fact(kind, key, value, frame=frame_of.get((kind, key), last_frame if kind == "box" else None))
            old = mem.get((kind, key), [])
            if any(o.same(wanted) for o in old):
                return
            if old and refine:
                tags, text = F.render(wanted)
                ops.append(MemoryOperation(type="UPDATE", id=old[0].record_id, tags=tags, text=text,
                                           reason="refine the running count"))
                return
            for o in old:
                tags, text = F.past_version(thought.records[o.record_id])  # type: ignore[index]
                ops.append(MemoryOperation(type="UPDATE", id=o.record_id, tags=tags, text=text,
                                           reason="the state changed: keep this as a past fact"))
            create(wanted, reason_new if not old else "the new state after the change")

        for box, contents in b.boxes.items():
            reconcile("box", box, list(contents), "observed inside the box in the wrist view")
        if b.table_start:
            reconcile("table", "table", list(b.table_start), "what lay on the table before sorting began")
        for toy, spot in b.layout.items():
            reconcile("layout", toy, spot, "the original layout is needed to restore it later")
        if b.recipe is not None:
            reconcile("recipe", "recipe", dict(b.recipe), "read from the recipe card in the wrist view")
        if b.family == "counting":
            counts = Counter(h.obj for h in b.history if h.verb == "pick" and h.dst == "bowl" and h.obj)
            if counts:
                merged = {k: max(counts.get(k, 0), b.bowl.get(k, 0)) for k in {*counts, *b.bowl}}
                reconcile("progress", "bowl", merged, "track how many ingredients went into the bowl", refine=True)
        for said in _worth_keeping(ctx):
            reconcile("pref", U.norm(said), said, "the user's words constrain the plan")
        return ops

    # ---------------------------------------------------------------------------------------
    def _summary(self, thought: Thought, plan: PlanList, ops: Sequence[MemoryOperation]) -> str:
        b = thought.beliefs
        parts = [f"Task: {_family_words(b.family)}."]
        parts += [n[0].upper() + n[1:] + "." for n in thought.notes]
        if b.boxes:
            parts.append("Box contents: " + "; ".join(f"{k}: {', '.join(v) or 'empty'}" for k, v in b.boxes.items()) + ".")
        if b.recipe:
            parts.append(f"Recipe per serving: {F.counts_text(b.recipe)}.")
        if b.layout:
            parts.append("Original layout: " + ", ".join(f"{k} on {v}" for k, v in b.layout.items()) + ".")
        if b.messages:
            parts.append(f"The user said: {' / '.join(b.messages)}.")
        writes = Counter(op.type for op in ops)
        if writes:
            parts.append("Memory: " + ", ".join(f"{n} {t}" for t, n in writes.items()) + ".")
        cur = plan.current
        parts.append(f"Next: {cur.text}." if cur else "Every subtask is done.")
        return " ".join(parts)

    def _nominate(self, recent: Sequence[LabelledImage], ctx: Context, thought: Thought) -> list[int]:
        """Recent frames worth keeping: an inspected interior, the recipe card, the untouched layout."""
        views = self._views(recent, ctx.family)
        out = []
        for i, v in enumerate(views, start=1):
            if v.recipe or (v.wrist_kind == "box_interior" and v.wrist_objects):
                out.append(i)
        if ctx.family == "rearrangement" and not any(h.verb == "pick" for h in thought.beliefs.history) and views:
            out.insert(0, 1)
        return sorted(set(out))[:4]


# ------------------------------------------------------------------------------------------
# helpers


def _absorb(b: R.Beliefs, fact: F.Fact) -> None:
    if fact.kind == "box":
        b.boxes[fact.key] = list(fact.value)
    elif fact.kind == "layout":
        b.layout.setdefault(fact.key, fact.value)
    elif fact.kind == "table" and b.table_start is None:
        b.table_start = list(fact.value)
    elif fact.kind == "recipe" and fact.value:
        b.recipe = dict(fact.value)
    elif fact.kind == "progress":
        for k, v in fact.value.items():
            b.bowl[k] = max(b.bowl.get(k, 0), v)


def _facts_in(view: View, current: U.Subtask | None, family: R.Family, *, history_empty: bool,
              card_ok: bool = False) -> list[F.Fact]:
    """Facts one frame shows: a box's contents, the recipe, the untouched layout."""
    out: list[F.Fact] = []
    reading = current is not None and current.verb == "inspect" and current.place == "recipe card"
    if view.recipe and (reading or card_ok or view.wrist_over == "recipe card"):  # not a glimpse in passing
        out.append(F.Fact("recipe", "recipe", dict(view.recipe)))
    if view.wrist_kind == "box_interior":
        # Which box: where the front view puts the wrist, else the box being inspected (the arm
        # hovers over it); a pick's frames may look into other boxes in passing, so they need
        # the front view's word.
        box = view.wrist_over if U.place_kind(view.wrist_over or "") == "box" else None
        if box is None and view.wrist_over is None and current is not None and current.verb == "inspect" \
                and U.place_kind(current.place or "") == "box":
            box = current.place
        objs = [o for o in view.wrist_objects if o != view.held and o in R.TOYS]
        if box is not None and objs:
            out.append(F.Fact("box", box, objs))
    if family == "object_search" and history_empty:
        loose = sorted(o for o, p in view.front.items() if o in R.TOYS and U.place_kind(p) != "box")
        if loose:
            out.append(F.Fact("table", "table", loose))
    if family == "rearrangement" and history_empty:
        for obj, place in view.front.items():
            if obj in R.TOYS and U.place_kind(place) == "spot":  # a numbered spot, or "table" when unclear
                out.append(F.Fact("layout", obj, place))
    return out


def _one_box_each(observed: list[F.Fact], current: U.Subtask | None) -> None:
    """An object seen in two boxes within one request is in one of them only: the box being
    inspected, else the box of the latest frame that shows it (earlier frames of a sample may
    look into a neighbour on the way)."""
    claims: dict[str, str] = {}
    inspecting = current.place if current is not None and current.verb == "inspect" else None
    for fact in sorted((f for f in observed if f.kind == "box"), key=lambda f: f.frame or 0):
        for o in fact.value:
            if o not in claims or claims[o] != inspecting:
                claims[o] = fact.key
    for fact in [f for f in observed if f.kind == "box"]:
        fact.value = [o for o in fact.value if claims.get(o, fact.key) == fact.key]
        if not fact.value:
            observed.remove(fact)


def _merge_observed(b: R.Beliefs, observed: list[F.Fact], current: U.Subtask | None = None) -> None:
    """Newer frames override older frames and memory, except the layout (the earliest frame wins)."""
    _one_box_each(observed, current)
    where = {o: box for box, contents in b.boxes.items() for o in contents}
    for h in b.history:
        if h.verb == "pick" and h.obj and h.dst in b.boxes:
            where[h.obj] = h.dst
    for fact in list(observed):
        if fact.kind == "box" and any(where.get(o, fact.key) != fact.key for o in fact.value):
            # An object stays in its box unless this plan or the user moved it: a frame that
            # shows it in another box was misattributed (the arm passing over a neighbour).
            observed.remove(fact)
    for fact in observed:
        if fact.kind == "box":
            old = b.boxes.get(fact.key, [])
            # keep the order: what was known first (the inspected object) stays first
            b.boxes[fact.key] = [o for o in old if o in fact.value] + [o for o in fact.value if o not in old]
        elif fact.kind == "layout":
            if fact.key not in b.layout:
                b.layout[fact.key] = fact.value
        elif fact.kind == "table":
            if b.table_start is None:
                b.table_start = list(fact.value)
        elif fact.kind == "recipe":
            # the fullest reading of the card wins: a partial view shows fewer icons, never more
            if b.recipe is None or sum(fact.value.values()) >= sum(b.recipe.values()):
                b.recipe = dict(fact.value)
        else:
            _absorb(b, fact)
    # keep only the earliest frame that shows each layout fact
    seen: set[tuple[str, str]] = set()
    for fact in list(observed):
        if fact.kind in ("layout", "table"):
            k = (fact.kind, fact.key)
            kept = b.layout.get(fact.key) if fact.kind == "layout" else b.table_start
            if k in seen or kept != fact.value:
                observed.remove(fact)
            seen.add(k)


def _apply_history(b: R.Beliefs) -> None:
    """Objects this plan put into known boxes are inside them now."""
    for h in b.history:
        if h.verb == "pick" and h.dst in b.boxes and h.obj and h.obj not in b.boxes[h.dst]:
            b.boxes[h.dst].append(h.obj)


def _apply_removals(b: R.Beliefs) -> None:
    for h in b.history:
        if h.verb == "pick" and h.src in b.boxes and h.obj in b.boxes[h.src] and h.dst != h.src:
            b.boxes[h.src] = [o for o in b.boxes[h.src] if o != h.obj]


def _worth_keeping(ctx: Context) -> list[str]:
    """User words that change the plan: the instruction's preference and later preference changes."""
    out = []
    pref = R.preference_sentence(ctx.instruction)
    if pref:
        out.append(pref)
    for m in ctx.messages:
        if R.human_additions([m]):
            continue  # a scene change: kept as the box's new contents instead
        out.append(m)
    return out


def _owner(instruction: str) -> str | None:
    m = re.search(r"\b([A-Z][a-z]+)'s\s+favou?rite", instruction)
    return m.group(1).lower() if m else None


def _query_reason(tag: str) -> str:
    if tag.endswith("_box") and tag != "storage_box":
        return f"what is inside the {tag.replace('_', ' ')}"
    return {
        F.RECIPE_TAG: "how many of each ingredient one serving needs",
        "bowl": "how many ingredients are already in the bowl",
        F.LAYOUT_TAG: "where each toy stood originally",
        "storage_box": "which toys are in the storage box",
        F.USER_TAG: "the user's preferences and requests",
    }.get(tag, "the user's preference")


def _family_words(family: R.Family) -> str:
    return {
        "object_search": "search the boxes, sort the table objects by colour, bring the favourite",
        "counting": "read the recipe and put the ingredients into the bowl one at a time",
        "rearrangement": "collect the toys into the storage box and later restore them",
        "unknown": "follow the instruction",
    }[family]


def _line(step: R.Step) -> str:
    return step.sub.render()


__all__ = ["DEFAULT_MISS_RATE", "Brain"]
