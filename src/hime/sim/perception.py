"""The stand-in VLM's eyes: what a careful model could read off the two camera images.

The stand-in server must answer from the pixels a request carries, never from the simulator, or
a method that drops a frame would still get a perfect answer and the benchmark would measure
nothing. So this module takes images only (HxWx3 uint8, possibly JPEG-roundtripped) plus the
public set-up knowledge a person writes down before running a real robot: what the objects look
like and where the named places are (`hime.sim.catalog`), and the front camera's fixed
calibration. It must not import the world, the tasks or the harness.

How it reads:
- Colour: each pixel is matched to a catalog colour by chromaticity (r, g of the normalised RGB),
  which shading scales away, with a brightness band per colour so that white, grey and black
  surfaces are told apart by how bright they are (a 6-bit lookup table per palette keeps this
  at one table read a pixel). Colours that are twins by design (red block / tomato, yellow
  duck / cheese, green cylinder / lettuce; the mushroom shares the box walls' brown) are
  separated by a `vocabulary` of the names a task can contain: toys and ingredients never
  share a task, and without a vocabulary the table set-up decides.
- Blobs: connected components of one colour above a minimum area (JPEG chroma bleed at colour
  edges produces thin fringes of the "wrong" colour; the area floor and an opening remove them).
- Wrist view: the surface that fills the view's centre says where the camera looks: the black
  lining is a box interior, the bowl's blue-grey the bowl, white a plate, or the recipe card
  when faintly warm (its paper is (245,245,240)); the card's icon patches are counted per
  colour, and only objects lying in the central place are listed (not a neighbour's contents
  at the view's edge).
- Front view: the table set-up is recognised from the places' colours where they stand; object
  blobs are back-projected through the fixed front camera onto the table plane and assigned
  to the nearest place; an object the fingers bracket (or lifted against the backdrop and
  touching the arm) is held; the home pose is recognised by the gripper's cross bar; the
  gripper's image column names the place the wrist is over, among places of the kind the
  wrist view shows.

Known limits (measured in tests/test_perception.py): `held` is conservative (about 2/3 of the
frames with an object in the gripper; the fingers often hide it) and may fire at the instant
of grasp or release; the largest blob speaks for a kind with several copies; a front-view
object half hidden by the arm can be placed on the bare "table".
"""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field
from scipy import ndimage

from hime.sim import catalog

PlaceKind = Literal["box_interior", "card", "bowl", "plate", "table"]

INGREDIENTS: tuple[str, ...] = ("tomato", "cheese", "lettuce", "mushroom")
"""The counting task's objects; every other catalog object is a toy. The two sets never share a task."""
TOYS: tuple[str, ...] = tuple(n for n in catalog.OBJECTS if n not in INGREDIENTS)
if not set(INGREDIENTS) <= set(catalog.OBJECTS):
    raise ImportError(f"perception's ingredient list {INGREDIENTS} is out of step with the catalog")


class Sight(BaseModel):
    """What one composite frame shows, in the vocabulary of plans and prompts."""

    wrist_place_kind: PlaceKind | None = None
    """What fills the wrist camera's view; None when nothing dominates (e.g. moving between places)."""
    wrist_objects: list[str] = Field(default_factory=list)
    """Catalog object names visible in the wrist view (e.g. inside a box being inspected)."""
    recipe: dict[str, int] | None = None
    """Per-serving ingredient counts when the wrist view shows the recipe card (N patches = N)."""
    front_objects: dict[str, str] = Field(default_factory=dict)
    """Object name -> nearest named place where the front view sees it (on the table, a plate, a spot)."""
    held: str | None = None
    """Object apparently held in the gripper."""
    arm_home: bool = False
    """The arm is in the home pose (front view)."""
    wrist_over: str | None = None
    """Best guess of the place the wrist is over (front view arm position); None when unsure."""


# --------------------------------------------------------------------------------------------
# colour model


@dataclass(frozen=True)
class Colour:
    """One reference colour: its chromaticity and the brightness band it may appear in."""

    name: str
    rgb: tuple[int, int, int]
    tol: float
    """Largest chromaticity distance (in r, g of normalised RGB) still matched to this colour."""
    lo: float
    hi: float
    """Brightness (R+G+B) relative to the albedo's that a lit or shaded surface may show."""

    @property
    def chroma(self) -> np.ndarray:
        s = float(sum(self.rgb))
        return np.array([self.rgb[0] / s, self.rgb[1] / s], dtype=np.float32)


DARK = "dark"
WHITE = "white"
TABLE = "table"
BOWL = "bowl"
BOX = "box wall"
ARM = "arm"
_DARK_SUM = 75
"""R+G+B below this is "dark": the black box lining (renders ~10 per channel) or deep shadow,
whose chromaticity is noise. The arm's darkest grey renders ~37 per channel, above it."""

_BACKGROUND: tuple[Colour, ...] = (
    # card, plates and the backdrop: neutral and bright (the front view sees flat surfaces at ~0.73x)
    Colour(WHITE, catalog.CARD_RGB, 0.03, 0.55, 1.1),
    Colour(TABLE, catalog.TABLE_RGB, 0.035, 0.5, 1.25),
    Colour(BOWL, catalog.PLACES["bowl"].rgb, 0.03, 0.35, 1.3),
    Colour(BOX, catalog.PLACES["left box"].rgb, 0.045, 0.3, 1.4),
    # the arm's two greys (38,38,42)/(70,70,76) and the floor beyond the table
    Colour(ARM, (54, 54, 59), 0.02, 0.35, 1.7),
)


def _object_colour(name: str) -> Colour:
    return Colour(name, catalog.OBJECTS[name].rgb, 0.085, 0.3, 1.7)


@dataclass(frozen=True)
class Palette:
    colours: tuple[Colour, ...]

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.colours]


def palette_for(vocabulary: Sequence[str] | None) -> Palette:
    """The colours to tell apart: the candidate objects plus the scene's surfaces.

    Without a vocabulary every catalog object is a candidate and twins (red block / tomato) are
    decided by the nearest chromaticity, which is close to a coin toss: pass the task's names.
    """
    names = list(catalog.OBJECTS) if vocabulary is None else list(dict.fromkeys(vocabulary))
    unknown = [n for n in names if n not in catalog.OBJECTS]
    if unknown:
        raise ValueError(f"not catalog objects: {unknown}; known: {sorted(catalog.OBJECTS)}")
    objects = [_object_colour(n) for n in names]
    # A brown object (mushroom) shares the box walls' colour; the counting task has no boxes,
    # so when mushroom is a candidate the box-wall colour is dropped rather than shadowing it.
    background = [
        b
        for b in _BACKGROUND
        if not (b.name == BOX and any(float(np.linalg.norm(b.chroma - o.chroma)) < 0.04 for o in objects))
    ]
    return Palette(tuple(objects + background))


def _label_rgb(flat: np.ndarray, palette: Palette) -> np.ndarray:
    """Nearest admissible palette colour for each of N RGB rows (float32, N x 3)."""
    total = flat.sum(axis=1)
    chroma = flat[:, :2] / np.maximum(total, 1.0)[:, None]
    refs = np.stack([c.chroma for c in palette.colours])
    sums = np.array([float(sum(c.rgb)) for c in palette.colours], dtype=np.float32)
    tol = np.array([c.tol for c in palette.colours], dtype=np.float32)
    lo = np.array([c.lo for c in palette.colours], dtype=np.float32) * sums
    hi = np.array([c.hi for c in palette.colours], dtype=np.float32) * sums
    d2 = ((chroma[:, None, :] - refs[None, :, :]) ** 2).sum(axis=2)
    ok = (d2 < tol**2) & (total[:, None] >= lo) & (total[:, None] <= hi)
    labels = np.argmin(np.where(ok, d2, np.inf), axis=1).astype(np.int16)
    labels[~ok.any(axis=1)] = -1
    labels[total < _DARK_SUM] = -2
    return labels


_LUT_BITS = 6


@functools.lru_cache(maxsize=16)
def _lut(palette: Palette) -> np.ndarray:
    """Labels for every RGB quantised to 6 bits a channel: one table lookup per pixel at run time."""
    q = np.arange(1 << _LUT_BITS, dtype=np.float32) * (1 << (8 - _LUT_BITS)) + (1 << (7 - _LUT_BITS))
    r, g, b = np.meshgrid(q, q, q, indexing="ij")
    return _label_rgb(np.stack([r.ravel(), g.ravel(), b.ravel()], axis=1), palette)


def label_pixels(image: np.ndarray, palette: Palette) -> np.ndarray:
    """Per-pixel index into `palette.colours`; -1 unmatched, -2 dark."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an HxWx3 image, got shape {img.shape}")
    q = (img.astype(np.uint32) >> (8 - _LUT_BITS)).astype(np.uint32)
    index = (q[..., 0] << (2 * _LUT_BITS)) | (q[..., 1] << _LUT_BITS) | q[..., 2]
    return _lut(palette)[index]


@dataclass(frozen=True)
class Blob:
    name: str
    area: int
    centroid: tuple[float, float]
    """(row, col) in pixels."""
    bbox: tuple[int, int, int, int]
    """(row0, col0, row1, col1), end-exclusive."""
    mask: np.ndarray = field(repr=False, compare=False)


def _crop(mask: np.ndarray, margin: int) -> tuple[slice, slice] | None:
    """The bounding window of a mask's pixels, widened by a margin (morphology on it is cheap)."""
    rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    if rows.size == 0:
        return None
    h, w = mask.shape
    return (slice(max(0, rows[0] - margin), min(h, rows[-1] + margin + 1)),
            slice(max(0, cols[0] - margin), min(w, cols[-1] + margin + 1)))


def blobs_of(mask: np.ndarray, name: str, min_area: int, open_px: int = 1) -> list[Blob]:
    """Connected components of a mask, after an opening that strips JPEG colour fringes."""
    window = _crop(mask, 2 * open_px + 1)
    if window is None:
        return []
    sub = mask[window]
    if open_px:
        sub = ndimage.binary_opening(sub, iterations=open_px)
    lab, n = ndimage.label(sub)
    if n == 0:
        return []
    r_off, c_off = window[0].start, window[1].start
    flat = lab.ravel()
    areas = np.bincount(flat, minlength=n + 1)
    rows, cols = np.indices(lab.shape)
    sum_r = np.bincount(flat, weights=rows.ravel(), minlength=n + 1)
    sum_c = np.bincount(flat, weights=cols.ravel(), minlength=n + 1)
    out = []
    for k, sl in enumerate(ndimage.find_objects(lab), start=1):
        if sl is None or areas[k] < min_area:
            continue
        a = int(areas[k])
        full = np.zeros(mask.shape, dtype=bool)
        full[window] = lab == k
        bbox = (sl[0].start + r_off, sl[1].start + c_off, sl[0].stop + r_off, sl[1].stop + c_off)
        out.append(Blob(name, a, (sum_r[k] / a + r_off, sum_c[k] / a + c_off), bbox, full))
    return sorted(out, key=lambda b: -b.area)


def object_blobs(labels: np.ndarray, palette: Palette, min_area: int, region: np.ndarray | None = None) -> list[Blob]:
    """Blobs of every object colour in the palette (background colours excluded)."""
    out: list[Blob] = []
    for i, colour in enumerate(palette.colours):
        if colour.name not in catalog.OBJECTS:
            continue
        mask = labels == i
        if region is not None:
            mask &= region
        if int(mask.sum()) >= min_area:
            out.extend(blobs_of(mask, colour.name, min_area))
    return sorted(out, key=lambda b: -b.area)


def _mask(labels: np.ndarray, palette: Palette, name: str) -> np.ndarray:
    if name == DARK:
        return labels == -2
    names = palette.names
    return labels == names.index(name) if name in names else np.zeros(labels.shape, dtype=bool)


# --------------------------------------------------------------------------------------------
# the front camera's fixed calibration


@dataclass(frozen=True)
class Camera:
    """A MuJoCo-style pinhole camera: looks along -z of its frame, x right, y up, square pixels."""

    pos: tuple[float, float, float]
    xyaxes: tuple[float, float, float, float, float, float]
    fovy_deg: float
    size: int = 224

    @property
    def rotation(self) -> np.ndarray:
        x = np.asarray(self.xyaxes[:3], dtype=float)
        x /= np.linalg.norm(x)
        y = np.asarray(self.xyaxes[3:], dtype=float)
        y -= x * float(x @ y)
        y /= np.linalg.norm(y)
        return np.stack([x, y, np.cross(x, y)], axis=1)

    @property
    def focal(self) -> float:
        return (self.size / 2) / np.tan(np.radians(self.fovy_deg) / 2)

    def project(self, xyz: Sequence[float]) -> tuple[float, float]:
        """World point -> (row, col) pixel."""
        pc = self.rotation.T @ (np.asarray(xyz, dtype=float) - np.asarray(self.pos))
        depth = -pc[2]
        if depth <= 1e-6:
            raise ValueError(f"point {xyz} is behind the camera")
        c = self.size / 2
        return (c - self.focal * pc[1] / depth, c + self.focal * pc[0] / depth)

    def ray(self, row: float, col: float) -> np.ndarray:
        """Unit direction in the world of the ray through a pixel centre."""
        c = self.size / 2
        d = np.array([(col - c) / self.focal, -(row - c) / self.focal, -1.0])
        w = self.rotation @ d
        return w / np.linalg.norm(w)

    def on_plane(self, row: float, col: float, z: float) -> tuple[float, float] | None:
        """Where the ray through a pixel meets the horizontal plane at height z (None: it does not)."""
        d = self.ray(row, col)
        if abs(d[2]) < 1e-9:
            return None
        t = (z - self.pos[2]) / d[2]
        if t <= 0:
            return None
        p = np.asarray(self.pos) + t * d
        return (float(p[0]), float(p[1]))


# --------------------------------------------------------------------------------------------
# the wrist view

_WRIST_MIN_OBJECT = 30
"""Pixels: an object seen from the inspection height is hundreds; JPEG fringes are a handful."""
_CARD_MIN_PATCH = 12
_MIN_KIND_SCORE = 0.3
"""Centre-weighted share of the view a place's surface must fill for the wrist to be "at" it."""
_MIN_CARD_SCORE = 0.12
_CARD_TINT = 2.0
"""Mean (R+G)/2 - B over a white region above which it is the card (245,245,240), not a plate (235,235,235)."""


def _centre_weight(size: int = catalog.CAMERA_SIZE, sigma: float = 45.0) -> np.ndarray:
    """A Gaussian over the view, summing to 1: the wrist camera's axis is where it looks into."""
    r = np.arange(size, dtype=np.float32) - (size - 1) / 2
    g = np.exp(-(r**2) / (2 * sigma**2))
    w = g[:, None] * g[None, :]
    return w / w.sum()


_WEIGHT = _centre_weight()


def _central_region(mask: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, float]:
    """The component of a surface mask (holes filled) that weighs most at the view's centre."""
    mask = ndimage.binary_opening(mask, iterations=1)
    lab, n = ndimage.label(mask)
    if n == 0:
        return np.zeros(mask.shape, dtype=bool), 0.0
    scores = ndimage.sum_labels(weight, lab, np.arange(1, n + 1))
    k = int(np.argmax(scores)) + 1
    region = ndimage.binary_fill_holes(lab == k)
    return region, float((weight * region).sum())


def _tint(img: np.ndarray, mask: np.ndarray) -> float:
    """Mean (R+G)/2 - B over a mask: the card is printed on faintly warm paper, plates are neutral."""
    if not mask.any():
        return 0.0
    rgb = img[mask].astype(np.float32)
    return float(np.mean((rgb[:, 0] + rgb[:, 1]) / 2 - rgb[:, 2]))


@dataclass(frozen=True)
class WristReading:
    kind: PlaceKind | None
    objects: list[str]
    recipe: dict[str, int] | None


def _count_patches(labels: np.ndarray, palette: Palette, card: np.ndarray, ingredients: Sequence[str]) -> dict[str, int]:
    """Patches per ingredient, in the card's row order (top of the wrist view first).

    The order matters to a reader: a recipe is followed row by row, so the card's first row is
    what a careful cook puts in first (the wrist camera looks at the card from the same side
    every time, so its top row is the card's first).
    """
    inner = ndimage.binary_erosion(card, iterations=1)
    counts: dict[str, int] = {}
    rows: dict[str, list[float]] = {}
    for blob in object_blobs(labels, palette, _CARD_MIN_PATCH, region=inner):
        if blob.name in ingredients:
            counts[blob.name] = counts.get(blob.name, 0) + 1
            rows.setdefault(blob.name, []).append(blob.centroid[0])
    order = sorted(counts, key=lambda k: float(np.mean(rows[k])))
    return {k: counts[k] for k in order}


def read_wrist(wrist: np.ndarray, palette: Palette, ingredients: Sequence[str] = INGREDIENTS) -> WristReading:
    """What the wrist camera looks at (the surface filling its centre) and the objects in it.

    Only objects inside the central place count: from the travel height the view also shows
    the neighbouring boxes' contents at its edges, which a careful observer would not confuse
    with the box being inspected.
    """
    img = np.asarray(wrist)
    if img.shape[:2] != _WEIGHT.shape:
        raise ValueError(f"wrist view must be {_WEIGHT.shape[0]}x{_WEIGHT.shape[1]}, got {img.shape}")
    labels = label_pixels(img, palette)
    candidates: list[tuple[float, PlaceKind, np.ndarray]] = []
    for name, kind in ((DARK, "box_interior"), (WHITE, "plate"), (BOWL, "bowl")):
        region, score = _central_region(_mask(labels, palette, name), _WEIGHT)
        if kind == "plate" and _tint(img, region & _mask(labels, palette, WHITE)) > _CARD_TINT:
            kind = "card"
        # the card's print is legible from higher up than a box's floor is recognisable
        candidates.append((score / (_MIN_CARD_SCORE if kind == "card" else _MIN_KIND_SCORE), kind, region))
    score, kind, region = max(candidates, key=lambda c: c[0])
    if score < 1.0:
        table = float((_WEIGHT * _mask(labels, palette, TABLE)).sum())
        if table < 0.5:
            return WristReading(None, [], None)
        kind, region = "table", _WEIGHT.max() * 0.25 < _WEIGHT
    if kind == "card":
        return WristReading("card", [], _count_patches(labels, palette, region, ingredients))
    region = ndimage.binary_fill_holes(region)
    blobs = object_blobs(labels, palette, _WRIST_MIN_OBJECT)
    surface = {"box_interior": DARK, "bowl": BOWL, "plate": WHITE}.get(kind)
    inside = [b for b in blobs if (kind == "table" and region[int(b.centroid[0]), int(b.centroid[1])])
              or (surface is not None and _lies_in(b, region, labels, palette, surface))]
    return WristReading(kind, list(dict.fromkeys(b.name for b in inside)), None)


def _lies_in(blob: Blob, region: np.ndarray, labels: np.ndarray, palette: Palette, surface: str) -> bool:
    """An object lies in a place when the place's surface surrounds it, or when it touches that
    surface and no other (a tomato heap in the bowl touches bowl, dark seams and more tomatoes; a
    toy on the table beyond a box's far wall touches the box's dark lining and the table)."""
    if region[int(blob.centroid[0]), int(blob.centroid[1])]:
        return True
    r0, c0, r1, c1 = blob.bbox
    win = (slice(max(0, r0 - 8), r1 + 8), slice(max(0, c0 - 8), c1 + 8))
    if not (ndimage.binary_dilation(blob.mask[win], iterations=7) & region[win]).any():
        return False
    ring = ndimage.binary_dilation(blob.mask[win], iterations=2) & ~blob.mask[win]
    around = labels[win][ring]
    own = -2 if surface == DARK else palette.names.index(surface)
    objects = [i for i, c in enumerate(palette.colours) if c.name in catalog.OBJECTS]
    foreign = (around >= 0) & (around != own) & ~np.isin(around, objects)
    return float(foreign.mean()) < 0.15


def read_recipe(wrist: np.ndarray, ingredients: Sequence[str] = INGREDIENTS) -> dict[str, int] | None:
    """Per-serving counts on the recipe card filling the wrist view; None when no card is seen."""
    reading = read_wrist(wrist, palette_for(list(ingredients)), ingredients)
    return reading.recipe if reading.kind == "card" else None


# --------------------------------------------------------------------------------------------
# the front view

FRONT_CAMERA = Camera(catalog.FRONT_CAMERA_POS, catalog.front_camera_xyaxes(), catalog.FRONT_CAMERA_FOVY, catalog.CAMERA_SIZE)
"""The fixed third-person camera's calibration (public set-up knowledge, from the catalog)."""

_FRONT_MIN_OBJECT = 25
"""Pixels: a resting object is ~60-120 in the front view; shaded seams between two objects
can pass for a third colour over a dozen or so."""
_HORIZON_ROW = 84
"""Above this row the front view shows only the backdrop, the arm and anything it lifts."""
_FOOTPRINT = {"box": 0.06, "plate": 0.08, "bowl": 0.07, "card": 0.065, "spot": 0.06}
"""How far (m, in the table plane) from a place's centre an object still counts as at that place."""
_REST_Z = 0.018
"""Height of a resting object's centre (all catalog objects are 2.4-3.6 cm tall)."""


SEARCH_PLACES = ("left box", "middle box", "right box", "plate", "table")
COUNTING_PLACES = ("recipe card", "bowl", "left plate", "middle plate", "right plate", "table")
REARRANGE_PLACES = ("storage box", "spot 1", "spot 2", "spot 3", "spot 4", "plate", "table")
"""The three table set-ups (which catalog places share a scene)."""


def _sample(labels: np.ndarray, palette: Palette, xyz: Sequence[float], radius: int = 3) -> Counter[str]:
    r, c = FRONT_CAMERA.project(xyz)
    r0, c0 = round(r), round(c)
    size = labels.shape[0]
    win = labels[max(0, r0 - radius): min(size, r0 + radius + 1), max(0, c0 - radius): min(size, c0 + radius + 1)]
    names = palette.names
    return Counter(DARK if v == -2 else names[v] if v >= 0 else "?" for v in win.ravel().tolist())


def _looks_like(counts: Counter[str], name: str) -> bool:
    total = sum(counts.values())
    return total > 0 and counts[name] / total >= 0.4


def present_places(front: np.ndarray) -> list[str]:
    """The named places the front view shows, from each place's colour where it should stand.

    Some catalog places share a spot because no task uses both (left box / storage box, plate /
    right plate, right box / recipe card, middle box / bowl), and the arm often hides one of
    them, so the view decides which of the three table set-ups it shows (a box in the middle
    or on the right: the search boxes; a bowl, the card or the plates: counting; a lone box on
    the left: the storage box and the numbered spots) and returns that set-up's places.
    """
    palette = palette_for([])  # surfaces only: a brown mushroom must not hide a box wall
    labels = label_pixels(front, palette)

    def at(name: str, colour: str) -> bool:
        x, y, _ = catalog.PLACES[name].xyz
        kind = catalog.PLACES[name].kind
        # probes where the place's own surface shows even when objects stand on it
        probes = {
            "box": [(x + 0.057, y, 0.04)],  # the front wall, which hides the floor
            "bowl": [(x + 0.066, y, 0.05)],
            "plate": [(x, y - 0.048, 0.006), (x, y + 0.048, 0.006), (x + 0.05, y, 0.006)],
            "card": [(x, y - 0.05, 0.002), (x, y + 0.05, 0.002)],
        }[kind]
        return any(_looks_like(_sample(labels, palette, p, radius=2), colour) for p in probes)

    if at("middle box", BOX) or at("right box", BOX):
        return list(SEARCH_PLACES)
    if at("bowl", BOWL) or at("recipe card", WHITE) or sum(at(p, WHITE) for p in COUNTING_PLACES[2:5]) >= 2:
        return list(COUNTING_PLACES)
    if at("storage box", BOX) or at("left box", BOX):  # a lone box on the left
        return list(REARRANGE_PLACES)
    out = ["plate"] if at("plate", WHITE) else []
    out.append("table")
    return out


def _gripped(arm: np.ndarray, blob: Blob, reach: int = 4, rows_needed: int = 2) -> bool:
    """The fingers bracket the object (front view): it hangs in a closed gripper.

    Either arm pixels touch it on both sides in at least `rows_needed` rows around its middle
    (an object resting beside an open gripper has table between it and a finger), or it is up
    against the backdrop, above anything that stands on the table, and touches the arm.
    """
    mask = blob.mask
    r0, _, r1, _ = blob.bbox
    if blob.centroid[0] < _HORIZON_ROW:
        ring = ndimage.binary_dilation(mask[max(0, r0 - 4): r1 + 4], iterations=3)
        if (ring & arm[max(0, r0 - 4): r1 + 4]).any():
            return True
    mid = (r0 + r1 - 1) // 2
    hits = 0
    for r in range(max(r0, mid - 3), min(r1 - 1, mid + 3) + 1):
        cols = np.nonzero(mask[r])[0]
        if cols.size == 0:
            continue
        left = arm[r, max(0, cols.min() - reach): cols.min()].any()
        right = arm[r, cols.max() + 1: cols.max() + 1 + reach].any()
        hits += bool(left and right)
    return hits >= rows_needed


def _place_of_point(xy: tuple[float, float], places: Sequence[str]) -> str:
    """The named place an object resting at table point `xy` is in or on ("table" when none)."""
    best, best_d = "table", float("inf")
    for name in places:
        pl = catalog.PLACES[name]
        if name == "table":
            continue
        d = float(np.hypot(xy[0] - pl.xyz[0], xy[1] - pl.xyz[1]))
        if d <= _FOOTPRINT[pl.kind] and d < best_d:
            best, best_d = name, d
    return best


@dataclass(frozen=True)
class FrontReading:
    objects: dict[str, str]
    held: str | None
    arm_home: bool
    tip: tuple[float, float] | None
    """(row, col) of the gripper's lowest visible pixel, when the arm is seen."""
    places: list[str]


_HOME_BAR = (33, 34, (95, 128))
"""Home pose signature in the front view above the horizon: the row where the arm is widest
(the gripper's cross bar), that width, and the arm's column span (measured once on the home
render; tests re-measure it on the simulator)."""


def _arm_home(arm: np.ndarray) -> bool:
    top = arm[:_HORIZON_ROW]
    widths = top.sum(axis=1)
    if widths.max() == 0:
        return False
    row = int(np.argmax(widths))
    cols = np.nonzero(top.any(axis=0))[0]
    want_row, want_width, (lo, hi) = _HOME_BAR
    return bool(
        abs(row - want_row) <= 2
        and abs(int(widths[row]) - want_width) <= 4
        and cols.min() >= lo - 3
        and cols.max() <= hi + 3
    )


def _tip(arm: np.ndarray) -> tuple[float, float] | None:
    """Where the gripper is in the front view: the arm pixel reaching farthest sideways from
    the base's column (the waist turns the whole arm towards its target, the gripper at its end),
    and the lowest arm pixel in that column."""
    c_base = FRONT_CAMERA.project((0.0, 0.0, 0.0))[1]
    lab, n = ndimage.label(arm[_TIP_TOP_ROW:])
    if n == 0:
        return None
    robot = lab == int(np.argmax(np.bincount(lab.ravel())[1:])) + 1  # not stray grey pixels elsewhere
    rows, cols = np.nonzero(robot)
    if rows.size < 20:
        return None
    k = int(np.argmax(np.abs(cols - c_base)))
    near = np.abs(cols - cols[k]) <= 4
    return float(rows[near].max() + _TIP_TOP_ROW), float(cols[k])


def read_front(front: np.ndarray, palette: Palette, places: Sequence[str] | None = None) -> FrontReading:
    """Where the front view sees each object, what the gripper holds, and where the arm is."""
    img = np.asarray(front)
    labels = label_pixels(img, palette)
    places = list(places) if places is not None else present_places(img)
    arm = _mask(labels, palette, ARM)
    objects: dict[str, str] = {}
    held: str | None = None
    for blob in object_blobs(labels, palette, _FRONT_MIN_OBJECT):
        if held is None and _gripped(arm, blob):
            held = blob.name
            continue
        if blob.centroid[0] < _HORIZON_ROW:
            continue  # up in the air but not gripped: passing behind the arm, say
        xy = FRONT_CAMERA.on_plane(blob.centroid[0], blob.centroid[1], _REST_Z)
        if xy is None:
            continue
        place = _place_of_point(xy, places)
        if catalog.PLACES[place].kind == "card" or blob.name in objects:
            continue  # the card's icons are not objects; the largest blob of a kind speaks for it
        objects[blob.name] = place
    return FrontReading(objects, held, _arm_home(arm), _tip(arm), places)


_TIP_TOP_ROW = 15
"""Rows above this show the upper arm and elbow, which may lean sideways more than the gripper."""
_KIND_OF_VIEW = {"box_interior": "box", "plate": "plate", "card": "card", "bowl": "bowl"}
_OVER_MAX_PX = 22.0
_OVER_MARGIN_PX = 10.0


def wrist_over(tip: tuple[float, float] | None, kind: PlaceKind | None, places: Sequence[str]) -> str | None:
    """The place under the gripper, from where the front view sees the gripper.

    One view cannot tell the gripper's height or depth well, but the wrist view's kind (a box
    interior, a plate...) narrows the candidates to places that stand in different image
    columns (left/middle/right), so the gripper's column decides, and an answer comes only when
    one place is clearly nearest.
    """
    want = _KIND_OF_VIEW.get(kind or "")
    if tip is None or want is None:
        return None  # over the bare table or in transit: the height ambiguity makes any guess poor
    cands = [p for p in places if catalog.PLACES[p].kind == want]
    if not cands:
        return None
    dists = []
    for name in cands:
        x, y, _ = catalog.PLACES[name].xyz
        dists.append((abs(tip[1] - FRONT_CAMERA.project((x, y, 0.15))[1]), name))
    dists.sort()
    if dists[0][0] > _OVER_MAX_PX or (len(dists) > 1 and dists[1][0] - dists[0][0] < _OVER_MARGIN_PX):
        return None
    return dists[0][1]


# --------------------------------------------------------------------------------------------
# the entry points the stand-in brain calls


def _check(image: np.ndarray, what: str) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"{what} must be an HxWx3 uint8 image, got shape {img.shape} dtype {img.dtype}")
    return img


def see_pair(
    wrist: np.ndarray,
    front: np.ndarray,
    vocabulary: Sequence[str] | None = None,
    places: Sequence[str] | None = None,
) -> Sight:
    """Read one wrist/front pair (224x224 each).

    `vocabulary`: the object names the task can contain (toys and ingredients never share a
    task, and some of them look alike); without it the table set-up decides (a bowl or the
    recipe card: ingredients, else toys). `places`: the scene's place names, when the caller
    knows them; otherwise the front view decides which table set-up it shows.
    """
    wrist = _check(wrist, "wrist view")
    front = _check(front, "front view")
    if wrist.shape != front.shape or wrist.shape[:2] != (catalog.CAMERA_SIZE, catalog.CAMERA_SIZE):
        raise ValueError(f"expected two {catalog.CAMERA_SIZE}x{catalog.CAMERA_SIZE} views, got {wrist.shape} and {front.shape}")
    if places is not None:
        unknown = [p for p in places if p not in catalog.PLACES]
        if unknown:
            raise ValueError(f"not catalog places: {unknown}")
    if places is None:
        places = present_places(front)
    if vocabulary is None:  # the table set-up tells toys from ingredients, as a person would
        vocabulary = INGREDIENTS if "bowl" in places or "recipe card" in places else TOYS
    palette = palette_for(vocabulary)
    ingredients = [n for n in palette.names if n in INGREDIENTS] or list(INGREDIENTS)
    w = read_wrist(wrist, palette, ingredients)
    f = read_front(front, palette, places)
    return Sight(
        wrist_place_kind=w.kind,
        wrist_objects=w.objects,
        recipe=w.recipe,
        front_objects=f.objects,
        held=f.held,
        arm_home=f.arm_home,
        wrist_over=wrist_over(f.tip, w.kind, f.places),
    )


def see(composite: np.ndarray, vocabulary: Sequence[str] | None = None, places: Sequence[str] | None = None) -> Sight:
    """Read a composite frame: np.hstack([wrist, front]), 224x448, wrist LEFT (the prompts' layout)."""
    img = _check(composite, "composite frame")
    h, w = img.shape[:2]
    if w != 2 * h:
        raise ValueError(f"a composite frame is two square views side by side (H x 2H), got {h}x{w}")
    return see_pair(img[:, :h], img[:, h:], vocabulary, places)
