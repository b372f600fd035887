"""The stand-in's eyes: perception of request images, and judging a subtask's completion from them.

`hime.sim.perception` reads pixels; this module adapts its `Sight` to a small `View` (tolerant of
field names, so the two modules can evolve separately), caches readings (a turn-2 request repeats
turn 1's frames), and holds the one judgement both the Sentry and the Planner make: do these
frames show the subtask done?
"""

from __future__ import annotations

import hashlib
import itertools
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hime.sim.standin.understand import Subtask, place_kind

SeeFn = Callable[[np.ndarray, Sequence[str] | None], Any]


@dataclass
class View:
    """What one composite frame shows, in plan vocabulary."""

    wrist_kind: str | None = None
    wrist_objects: list[str] = field(default_factory=list)
    recipe: dict[str, int] | None = None
    front: dict[str, str] = field(default_factory=dict)
    """Object -> the named place the front view sees it on."""
    held: str | None = None
    arm_home: bool = False
    wrist_over: str | None = None


def to_view(sight: Any) -> View:
    """Adapt a perception reading (pydantic model, dataclass or dict) to a View."""
    get = sight.get if isinstance(sight, dict) else (lambda k, d=None: getattr(sight, k, d))
    front = dict(get("front_objects", None) or {})
    for place, obj in (get("front_layout", None) or {}).items():  # place -> object variant
        front.setdefault(obj, place)
    return View(
        wrist_kind=get("wrist_place_kind", None),
        wrist_objects=list(get("wrist_objects", None) or []),
        recipe=dict(get("recipe")) if get("recipe", None) else None,
        front=front,
        held=get("held", None),
        arm_home=bool(get("arm_home", False)),
        wrist_over=get("wrist_over", None),
    )


def _perception_see(image: np.ndarray, vocabulary: Sequence[str] | None) -> Any:
    from hime.sim import perception  # imported late: scipy is only needed when serving

    see = perception.see
    try:
        return see(image, vocabulary=list(vocabulary) if vocabulary is not None else None)
    except TypeError:
        return see(image)


class Eyes:
    """Perception with a small LRU cache keyed by the pixels (thread-safe: the server is threaded)."""

    def __init__(self, see: SeeFn | None = None, cache_size: int = 512) -> None:
        self._see: SeeFn = see or _perception_see
        self._cache: OrderedDict[str, View] = OrderedDict()
        self._size = cache_size
        self._lock = threading.Lock()

    def look(self, image: np.ndarray, vocabulary: Sequence[str] | None = None) -> View:
        key = hashlib.blake2b(np.ascontiguousarray(image).tobytes(), digest_size=16).hexdigest()
        key += "|" + ",".join(vocabulary or ())
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        view = to_view(self._see(image, vocabulary))
        with self._lock:
            self._cache[key] = view
            while len(self._cache) > self._size:
                self._cache.popitem(last=False)
        return view


# --------------------------------------------------------------------------------------------
# completion judgement

STILL_MEAN_ABS = 2.5
"""Mean absolute pixel change between frames below which the arm is taken to be at rest (JPEG noise ~1)."""


def still(frames: Sequence[np.ndarray], n: int = 3) -> bool:
    """The last `n` frames barely differ: the arm has stopped (after a release, at home...)."""
    tail = list(frames)[-n:]
    if len(tail) < 2:
        return False
    diffs = [float(np.mean(np.abs(a.astype(np.int16) - b.astype(np.int16)))) for a, b in itertools.pairwise(tail)]
    return max(diffs) < STILL_MEAN_ABS


_DEST_VIEW = {"box": "box_interior", "bowl": "bowl", "plate": "plate", "card": "card"}


def shows_place(view: View, place: str) -> bool:
    """The wrist view looks into/at `place` (and the arm is over it, when perception can tell)."""
    want = _DEST_VIEW.get(place_kind(place))
    if want is None or view.wrist_kind != want:
        return False
    return view.wrist_over is None or view.wrist_over == place


def placed(view: View, obj: str, dst: str) -> bool:
    """`obj` is at `dst` and not in the gripper."""
    if view.held == obj:
        return False
    if view.front.get(obj) == dst:
        return True
    return shows_place(view, dst) and obj in view.wrist_objects and place_kind(dst) in ("box", "bowl")


def judge(sub: Subtask | None, views: Sequence[View], frames: Sequence[np.ndarray]) -> bool:
    """Do these frames (oldest first) show the subtask completed? A careful observer's rules:

    inspect: the wrist view shows the place (a box's black interior, the card); pick & place: the
    object was seen released at the destination (held, then at the destination not held), or the
    arm rests with the object at the destination; reset: the arm is in the home pose at the end.
    """
    if sub is None or not views:
        return False
    last = views[-1]
    if sub.verb == "reset":
        return last.arm_home
    if sub.verb == "inspect":
        assert sub.place is not None
        hits = [v for v in views[-4:] if shows_place(v, sub.place)]
        if place_kind(sub.place) == "card":
            return any(v.recipe for v in hits)
        return bool(hits)
    assert sub.obj is not None and sub.dst is not None
    if last.held == sub.obj:
        return False
    held_at = [i for i, v in enumerate(views) if v.held == sub.obj]
    if held_at and any(placed(v, sub.obj, sub.dst) for v in views[held_at[-1] + 1:]):
        return True
    return placed(last, sub.obj, sub.dst) and still(frames) and not _left_behind(last, sub)


def _left_behind(view: View, sub: Subtask) -> bool:
    """A one-of-a-kind object from the table or a spot is still seen outside the destination.

    (A same-kind twin may already sit in the destination box, so seeing the kind there proves
    nothing while the front view still shows the object lying out.) Plates hold several copies
    of an ingredient, so the test does not apply to them.
    """
    if sub.src is None or place_kind(sub.src) != "spot" or sub.obj is None:
        return False
    where = view.front.get(sub.obj)
    return where is not None and where != sub.dst and place_kind(where) != "box"
