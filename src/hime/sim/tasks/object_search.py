"""Object Search: inspect three opaque boxes, sort table objects by colour, fetch the favourite.

Per seed: which toy each box hides, which two boxes get a same-coloured twin from the table,
where the twins lie, the person's name in the preference and the toy the human adds. The
preference names the toy in the box that gets no twin ("whatever ends up sharing a box with
the <C>"), and mid-sorting the human drops a new toy into that very box: the favourite is the
new toy, so the Planner needs both what it saw while inspecting (where the C is) and the
revised box contents after the human's message.
"""

from __future__ import annotations

import numpy as np

from hime.sim import catalog
from hime.sim.scene import ObjectPlacement, SceneLayout
from hime.sim.tasks.base import SENTRY_CRITERIA, GtSubtask, HumanEvent, Task, article, colour, count_kind

TOYS = ("red block", "blue ball", "green cylinder", "yellow duck", "purple block", "orange ball",
        "cyan cylinder", "pink block")
BOXES = ("left box", "middle box", "right box")
TABLE_SPOTS = ((0.43, -0.12), (0.44, 0.02), (0.37, -0.05))
NAMES = ("Lily", "Tom", "Ana", "Max")
EVENT_FALLBACK_STEP = 1000

TAGS = ("Tag examples: box contents, left box, middle box, right box, inspected, table objects, "
        "sorted, preference, favourite, user said, plate")


def make(seed: int) -> Task:
    rng = np.random.default_rng(seed)
    kinds = [str(k) for k in rng.choice(TOYS, size=4, replace=False)]
    hidden = dict(zip(BOXES, kinds[:3], strict=True))
    added = kinds[3]
    order = [int(i) for i in rng.permutation(3)]
    b1, b2, b3 = (BOXES[i] for i in order)
    x, y, c = hidden[b1], hidden[b2], hidden[b3]
    spots = [TABLE_SPOTS[i] for i in rng.permutation(3)[:2]]
    person = str(rng.choice(NAMES))

    objects = [ObjectPlacement(id=f"{hidden[b]}#1" if b in (b1, b2) else hidden[b], kind=hidden[b],
                               xyz=(*_box_xy(b), 0.03)) for b in BOXES]
    for kind, (sx, sy) in zip((x, y), spots, strict=True):
        jitter = rng.uniform(-0.01, 0.01, size=2)
        objects.append(ObjectPlacement(id=f"{kind}#2", kind=kind, xyz=(sx + jitter[0], sy + jitter[1], 0.03),
                                       yaw=float(rng.uniform(-0.5, 0.5))))
    objects.append(ObjectPlacement(id=added, kind=added, xyz=None))
    layout = SceneLayout(places=[*BOXES, "plate", "table"], objects=objects)

    prefs = (
        f"{person}'s favourite object is whatever ends up sharing a box with the {c}.",
        f"My favourite object will be the one that ends up in the same box as the {c}.",
    )
    pref = prefs[int(rng.integers(len(prefs)))]
    instruction = (
        "Three boxes on the table hide one object each. Inspect every box, then put each object on the "
        f"table into the box that holds an object of the same colour. {pref} Finally bring me my "
        "favourite object: put it on the plate."
    )

    def sorted_into(kind: str, box: str):
        return lambda w: count_kind(w, box, kind) >= 2

    after_sorted = int(rng.integers(1, 3))  # the human acts after the first or the second sorting

    def due(w, step: int) -> bool:
        n_sorted = int(sorted_into(x, b1)(w)) + int(sorted_into(y, b2)(w))
        return n_sorted >= after_sorted or step >= EVENT_FALLBACK_STEP

    event = HumanEvent(text=f"I just put {article(added)} {added} into the {b3}.", due=due,
                       apply=lambda w: w.put(added, b3))
    events = [event]
    subtasks = [GtSubtask(f"inspect {b}", done=(lambda w, b=b: w.inspected(b))) for b in BOXES]
    subtasks += [
        GtSubtask(f"pick up {x} from table and place it to {b1}", done=sorted_into(x, b1),
                  facts=[{b1, colour(x)}]),
        GtSubtask(f"pick up {y} from table and place it to {b2}", done=sorted_into(y, b2),
                  facts=[{b2, colour(y)}]),
        GtSubtask(f"pick up {added} from {b3} and place it to plate",
                  done=lambda w: count_kind(w, "plate", added) >= 1,
                  facts=[{b3, colour(added)}],
                  ready=lambda w: event.fired_at is not None),
    ]
    return Task(
        name="object_search", seed=seed, instruction=instruction, sentry_criteria=SENTRY_CRITERIA,
        tag_examples=TAGS, layout=layout, subtasks=subtasks, events=events,
        secrets={"hidden": hidden, "added": added, "favourite": added, "favourite_box": b3,
                 "table_objects": [x, y], "targets": {x: b1, y: b2}, "event_after_sorted": after_sorted},
    )


def _box_xy(box: str) -> tuple[float, float]:
    p = catalog.PLACES[box].xyz
    return p[0], p[1]
