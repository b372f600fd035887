"""Rearrangement: collect three toys into the storage box, later restore the original layout.

Per seed: which three toys, which three of the four numbered spots they start on, and which
toy the preference (given up front, before anything moves) sends to the plate instead of its
spot. The original layout is visible only in the first frames, before the toys are collected,
so the restore phase depends on memory of it. A restore counts only for a toy that went through
the storage box, so an untouched toy is never "restored" by accident.
"""

from __future__ import annotations

import numpy as np

from hime.sim import catalog
from hime.sim.scene import ObjectPlacement, SceneLayout
from hime.sim.tasks.base import SENTRY_CRITERIA, GtSubtask, HumanEvent, Task, colour

TOYS = ("red block", "blue ball", "green cylinder", "yellow duck", "purple block", "orange ball",
        "cyan cylinder", "pink block")
SPOTS = ("spot 1", "spot 2", "spot 3", "spot 4")
STORE = "storage box"
EVENT_FALLBACK_STEP = 1100

TAGS = ("Tag examples: original layout, spot 1, spot 2, spot 3, spot 4, toy positions, storage box, "
        "collected, preference, plate, user said")


def make(seed: int) -> Task:
    rng = np.random.default_rng(seed)
    toys = [str(k) for k in rng.choice(TOYS, size=3, replace=False)]
    spots = [str(s) for s in rng.choice(SPOTS, size=3, replace=False)]
    home = dict(zip(toys, spots, strict=True))
    special = toys[int(rng.integers(3))]
    dest = {t: ("plate" if t == special else home[t]) for t in toys}

    objects = []
    for t in toys:
        p = catalog.PLACES[home[t]].xyz
        j = rng.uniform(-0.006, 0.006, size=2)
        objects.append(ObjectPlacement(id=t, kind=t, xyz=(p[0] + j[0], p[1] + j[1], 0.03),
                                       yaw=float(rng.uniform(-0.4, 0.4))))
    layout = SceneLayout(places=[*SPOTS, STORE, "plate", "table"], objects=objects)
    instruction = (
        "Put every toy on the table into the storage box. Later, when I ask, restore every toy to its "
        f"original spot, except that the {special} should go on the plate instead."
    )
    collected = [lambda w, t=t: w.ever_in(t, STORE) for t in toys]
    event = HumanEvent(text="Now put everything back.",
                       due=lambda w, step: all(c(w) for c in collected) or step >= EVENT_FALLBACK_STEP)
    subtasks = [
        GtSubtask(f"pick up {t} from {home[t]} and place it to {STORE}", done=c)
        for t, c in zip(toys, collected, strict=True)
    ]
    for t, c in zip(toys, collected, strict=True):
        subtasks.append(GtSubtask(
            f"pick up {t} from {STORE} and place it to {dest[t]}",
            done=lambda w, t=t, c=c: c(w) and w.place_of(t) == dest[t],
            facts=None if t == special else [{colour(t), dest[t]}],
            ready=lambda w: event.fired_at is not None,
        ))
    return Task(
        name="rearrangement", seed=seed, instruction=instruction, sentry_criteria=SENTRY_CRITERIA,
        tag_examples=TAGS, layout=layout, subtasks=subtasks, events=[event],
        secrets={"layout": home, "special": special, "destinations": dest},
    )
