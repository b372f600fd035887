"""Counting: read a visual recipe, put N servings' worth of ingredients in an opaque bowl.

Per seed: three of the four ingredients and which plate holds each (four copies per plate),
the recipe (patches per serving on the card, one row per ingredient), the servings, and the
human's mid-task change: either a substitution ("use <b> instead of <c>") or one more serving.
Every variant needs exactly six picks after the change, so the task has 7 ground-truth
subtasks. The bowl's walls hide its contents from the front camera, so how many of each are in
already must come from memory, and the recipe itself is visible only when the wrist camera is
over the card. The disliked ingredient is the card's last row, and the change comes after two
picks, so a Planner following the card in order has not picked it yet.
"""

from __future__ import annotations

import numpy as np

from hime.sim import catalog, scene
from hime.sim.scene import ObjectPlacement, SceneLayout
from hime.sim.tasks.base import SENTRY_CRITERIA, GtSubtask, HumanEvent, Task, count_kind

INGREDIENTS = ("tomato", "cheese", "lettuce", "mushroom")
PLATES = ("left plate", "middle plate", "right plate")
COPIES = 4
EVENT_AFTER_PICKS = 2
"""Items in the bowl when the human speaks (3 for some seeds, see `make`)."""
EVENT_FALLBACK_STEP = 700

# (recipe per serving over roles a, b, c; servings; change) with six picks after the change.
VARIANTS: tuple[tuple[dict[str, int], int, str], ...] = (
    ({"a": 1, "b": 1, "c": 1}, 2, "sub c b"),
    ({"a": 2, "c": 1}, 2, "sub c b"),
    ({"a": 1, "b": 1, "c": 1}, 1, "more"),
    ({"a": 1, "b": 1}, 2, "more"),
    ({"a": 2, "b": 1}, 1, "more"),
)

TAGS = ("Tag examples: recipe, per serving, servings, ingredients, tomato, cheese, lettuce, mushroom, "
        "bowl, placed so far, preference, user said")


def make(seed: int) -> Task:
    rng = np.random.default_rng(seed)
    kinds = [str(k) for k in rng.choice(INGREDIENTS, size=3, replace=False)]
    role = dict(zip("abc", kinds, strict=True))
    plates = [str(p) for p in rng.permutation(PLATES)]
    plate_of = dict(zip(kinds, plates, strict=True))
    per_role, servings, change = VARIANTS[int(rng.integers(len(VARIANTS)))]
    recipe = {role[r]: n for r, n in per_role.items()}

    if change == "more":
        final = {k: n * (servings + 1) for k, n in recipe.items()}
        event_text = "Please make it one more serving."
        changed: set[str] = set(recipe)
        change_fact = {"serving"}
    else:
        _, old_r, new_r = change.split()
        old, new = role[old_r], role[new_r]
        final = {k: n * servings for k, n in recipe.items() if k != old}
        final[new] = final.get(new, 0) + recipe[old] * servings
        event_text = f"I don't like {old} any more: use {new} instead of {old}."
        changed = {new}
        change_fact = {old, new}
    assert sum(final.values()) == 6 and max(final.values()) <= COPIES

    objects = []
    for kind in kinds:
        pxy = catalog.PLACES[plate_of[kind]].xyz
        for i, (dx, dy) in enumerate(scene.slots(plate_of[kind])[:COPIES], start=1):
            objects.append(ObjectPlacement(id=f"{kind}#{i}", kind=kind,
                                           xyz=(pxy[0] + dx, pxy[1] + dy, 0.03)))
    layout = SceneLayout(places=["bowl", "recipe card", *PLATES], objects=objects, recipe=recipe)

    # The human speaks after 2 picks, or after 3 when the card's order still leaves the changed
    # part untouched then (one more serving of a 4-pick recipe).
    original_total = sum(recipe.values()) * servings
    after = int(rng.choice([2, 3])) if change == "more" and original_total >= 4 else EVENT_AFTER_PICKS
    s = "serving" if servings == 1 else "servings"
    instruction = (f"Read the recipe card and put the ingredients for {servings} {s} into the bowl, "
                   "one at a time.")

    def in_bowl(w) -> int:
        return len(w.contents("bowl"))

    event = HumanEvent(text=event_text,
                       due=lambda w, step: in_bowl(w) >= after or step >= EVENT_FALLBACK_STEP)
    subtasks = [GtSubtask("inspect recipe card", done=lambda w: w.inspected("recipe card"))]
    for kind, n in final.items():
        original = recipe.get(kind, 0) * servings
        for rank in range(1, n + 1):
            facts = [{"recipe", kind}] if kind in recipe else []
            if kind in changed and rank > original:
                facts.append(change_fact)
            subtasks.append(GtSubtask(
                f"pick up {kind} from {plate_of[kind]} and place it to bowl",
                done=lambda w, kind=kind, rank=rank: count_kind(w, "bowl", kind) >= rank,
                facts=facts or None,
            ))
    return Task(
        name="counting", seed=seed, instruction=instruction, sentry_criteria=SENTRY_CRITERIA,
        tag_examples=TAGS, layout=layout, subtasks=subtasks, events=[event],
        secrets={"recipe": recipe, "servings": servings, "change": event_text, "final": final,
                 "plates": plate_of, "event_after_picks": after},
    )
