"""The stand-in's eyes: perception of request images, and judging a subtask's completion from them.

`hime.sim.perception` reads pixels; this module adapts its `Sight` to a small `View` (tolerant of
field names, so the two modules can evolve separately), caches readings (a turn-2 request repeats
turn 1's frames), and holds the one judgement both the Sentry and the Planner make: do these
frames show the subtask done?
"""

from __future__ import annotations

import hashlib
import itertools
import logging
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hime.sim.standin.understand import Subtask, place_kind

logger = logging.getLogger(__name__)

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
    vocab = list(vocabulary) if vocabulary is not None else None
    # Ingredients only ever share a table with the counting set-up (bowl, card, three plates):
    # naming its places keeps a half-hidden plate from being read as another set-up's box.
    places = list(perception.COUNTING_PLACES) if vocab and set(vocab) <= set(perception.INGREDIENTS) else None
    try:
        return see(image, vocabulary=vocab, places=places)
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
        try:
            view = to_view(self._see(image, vocabulary))
        except ValueError as exc:  # not a 224x448 composite, say: a model would see nothing it knows
            logger.info("perception cannot read a %s image: %s", getattr(image, "shape", "?"), exc)
            view = View()
        with self._lock:
            self._cache[key] = view
            while len(self._cache) > self._size:
                self._cache.popitem(last=False)
        return view


class LazyViews(Sequence[View]):
    """Views of a request's frames, read only when asked for: perception is the costly part
    (tens of ms a frame) and a Sentry verdict usually needs one or two of its eight frames."""

    def __init__(self, eyes: Eyes, images: Sequence[np.ndarray], vocabulary: Sequence[str] | None) -> None:
        self._eyes = eyes
        self._images = list(images)
        self._vocabulary = vocabulary
        self._views: dict[int, View] = {}

    def __len__(self) -> int:
        return len(self._images)

    def __getitem__(self, index):  # type: ignore[no-untyped-def, override]
        if isinstance(index, slice):
            return [self[i] for i in range(*index.indices(len(self)))]
        i = range(len(self))[index]
        if i not in self._views:
            self._views[i] = self._eyes.look(self._images[i], self._vocabulary)
        return self._views[i]


# --------------------------------------------------------------------------------------------
# completion judgement

STILL_MEAN_ABS = 0.4
"""Mean absolute pixel change between frames below which the arm is at rest (measured on renders: a held pose gives 0.0, identical frames JPEG-encode identically; slow moves near waypoints give 0.2-2)."""


def still(frames: Sequence[np.ndarray], n: int = 3) -> bool:
    """The last `n` frames barely differ: the arm has stopped (after a release, at home...)."""
    tail = list(frames)[-n:]
    if len(tail) < max(n, 2):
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


def judge(sub: Subtask | None, views: Sequence[View], frames: Sequence[np.ndarray], *,
          recent: int | None = 4, twins: bool | None = None) -> bool:
    """Do these frames (oldest first) show the subtask completed? A careful observer's rules:

    inspect: the wrist view shows the place (a box's black interior, the card); pick & place: the
    object was seen released at the destination (held, then at the destination not held), or the
    arm rests with the object at the destination; reset: the arm is in the home pose at the end.
    `recent` bounds how far back an inspection may have been seen (the Sentry's window can still
    hold the previous subtask's last frames); None looks at every frame (the Planner's frames are
    a sample over the current subtask only). `twins`: the destination may already hold an object
    of the same kind or colour (default: the bowl, which ingredients are put into repeatedly, and
    boxes, which objects are sorted into by colour; perception names objects by colour).
    """
    if sub is None or not len(views):
        return False
    last = views[-1]
    if sub.verb == "reset":
        return last.arm_home
    if sub.verb == "inspect":
        assert sub.place is not None
        start = 0 if recent is None else max(0, len(views) - recent)
        card = place_kind(sub.place) == "card"
        if recent is not None:
            # The Sentry: the interior shows already from the travel height, on the way down;
            # an inspection is a steady look from close above, so the last frames must show
            # the place and the arm must have stopped descending.
            tail = views[-2:]
            return len(tail) == 2 and all(
                shows_place(v, sub.place) and (v.recipe or not card) and v.wrist_over in (None, sub.place)
                for v in tail) and still(frames)
        hovering: bool | None = None
        for i in range(len(views) - 1, start - 1, -1):  # newest first: stop at the first sight
            v = views[i]
            if not shows_place(v, sub.place) or not (v.recipe or not card):
                continue
            if v.wrist_over == sub.place or (recent is None and i >= len(views) // 2):
                return True  # (a Planner sample's later half is this subtask's own hover)
            # Unsure where the wrist is: leaving the previous box looks the same as arriving at
            # this one, so only an arm at rest over an interior counts.
            if hovering is None:
                hovering = still(frames)
            if hovering:
                return True
        return False
    assert sub.obj is not None and sub.dst is not None
    if last.held == sub.obj:
        return False
    # The bowl may already hold a twin of the object (the second tomato): seeing the kind in it
    # proves nothing while the gripper may still hold this one (held is often hidden by the
    # fingers), so only an arm at rest after the release, or one that has risen clear of the
    # bowl with empty fingers, counts there.
    if twins is None:  # the Sentry cannot know: the bowl, or a box sorted by colour (a same-coloured object inside)
        twins = place_kind(sub.dst) in ("bowl", "box")
    if placed(last, sub.obj, sub.dst) and not _left_behind(last, sub):
        if still(frames):
            return True
        carried = any(views[i].held == sub.obj for i in range(len(views) - 2 if twins else len(views) - 1))
        # a sample over the subtask: it was carried, now it lies at the destination (with a twin
        # possibly there already: not seen held in the last two samples, tens of steps apart)
        if recent is None and carried and (not twins or (len(views) >= 3 and views[-2].held != sub.obj)):
            return True
    if twins or still(frames, n=len(frames)):
        return False  # nothing moved in the window: no release happened in it
    # A release in the window: held at its start (a pick takes far longer than a window, so a
    # release inside it means the object was held when it opened), then seen at the destination.
    first = next((i for i in range(min(2, len(views) - 1)) if views[i].held == sub.obj), None)
    if first is None:
        return False
    return any(placed(views[j], sub.obj, sub.dst) for j in range(len(views) - 1, first, -1))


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
