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
  surfaces are told apart by how bright they are. Colours that are twins by design (red block vs
  tomato, yellow duck vs cheese, green cylinder vs lettuce) are separated by passing a
  `vocabulary` of the names a task can contain: toys and ingredients never share a task.
- Blobs: connected components of one colour above a minimum area (JPEG chroma bleed at colour
  edges produces thin fringes of the "wrong" colour; the area floor and an opening remove them).
- Wrist view: a large black region is a box interior; a large near-white region with coloured
  icon patches is the recipe card (patches are counted per colour); a white disc is a plate.
- Front view: object blobs are back-projected through the fixed front camera onto the table
  plane and assigned to the nearest named place.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field
from scipy import ndimage

from hime.sim import catalog

PlaceKind = Literal["box_interior", "card", "bowl", "plate", "table"]

INGREDIENTS: tuple[str, ...] = ("tomato", "cheese", "lettuce", "mushroom")
"""The counting task's objects; every other catalog object is a toy. The two sets never share a task."""
TOYS: tuple[str, ...] = tuple(n for n in catalog.OBJECTS if n not in INGREDIENTS)
assert all(n in catalog.OBJECTS for n in INGREDIENTS)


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


def label_pixels(image: np.ndarray, palette: Palette) -> np.ndarray:
    """Per-pixel index into `palette.colours`; -1 unmatched, -2 dark."""
    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an HxWx3 image, got shape {img.shape}")
    total = img.sum(axis=2)
    safe = np.maximum(total, 1.0)
    chroma = np.stack([img[..., 0] / safe, img[..., 1] / safe], axis=-1)
    best = np.full(total.shape, np.inf, dtype=np.float32)
    labels = np.full(total.shape, -1, dtype=np.int16)
    for i, colour in enumerate(palette.colours):
        dist = np.linalg.norm(chroma - colour.chroma, axis=-1)
        ratio = total / float(sum(colour.rgb))
        ok = (dist < colour.tol) & (ratio >= colour.lo) & (ratio <= colour.hi) & (dist < best)
        best = np.where(ok, dist, best)
        labels = np.where(ok, i, labels)
    labels[total < _DARK_SUM] = -2
    return labels


@dataclass(frozen=True)
class Blob:
    name: str
    area: int
    centroid: tuple[float, float]
    """(row, col) in pixels."""
    bbox: tuple[int, int, int, int]
    """(row0, col0, row1, col1), end-exclusive."""


def blobs_of(mask: np.ndarray, name: str, min_area: int, open_px: int = 1) -> list[Blob]:
    """Connected components of a mask, after an opening that strips JPEG colour fringes."""
    if open_px:
        mask = ndimage.binary_opening(mask, iterations=open_px)
    lab, n = ndimage.label(mask)
    if n == 0:
        return []
    idx = np.arange(1, n + 1)
    areas = ndimage.sum_labels(np.ones_like(lab), lab, idx)
    cents = ndimage.center_of_mass(mask, lab, idx)
    slices = ndimage.find_objects(lab)
    out = []
    for a, c, s in zip(areas, cents, slices, strict=True):
        if a >= min_area:
            out.append(Blob(name, int(a), (float(c[0]), float(c[1])), (s[0].start, s[1].start, s[0].stop, s[1].stop)))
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
        if mask.any():
            out.extend(blobs_of(mask, colour.name, min_area))
    return sorted(out, key=lambda b: -b.area)


def _mask(labels: np.ndarray, palette: Palette, name: str) -> np.ndarray:
    names = palette.names
    if name == DARK:
        return labels == -2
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
"""Pixels: a whole object seen from the inspection height is hundreds; JPEG fringes are a handful."""
_CARD_MIN_PATCH = 12
_KIND_FRACTION = {"box_interior": 0.22, "card": 0.25, "plate": 0.25, "bowl": 0.2, "table": 0.35}


def _fill(mask: np.ndarray) -> np.ndarray:
    """The largest component of a mask with its holes filled (the card with its icons, the box floor)."""
    lab, n = ndimage.label(mask)
    if n == 0:
        return mask
    areas = ndimage.sum_labels(np.ones_like(lab), lab, np.arange(1, n + 1))
    return ndimage.binary_fill_holes(lab == (int(np.argmax(areas)) + 1))


def _squareness(region: np.ndarray) -> float:
    """Filled area over bounding-box area: ~1 for a card seen face-on, ~0.79 for a plate's disc."""
    rows, cols = np.nonzero(region)
    if rows.size == 0:
        return 0.0
    box = (rows.max() - rows.min() + 1) * (cols.max() - cols.min() + 1)
    return float(rows.size) / float(box)


def read_recipe(wrist: np.ndarray, ingredients: Sequence[str] = INGREDIENTS) -> dict[str, int] | None:
    """Count the icon patches of each ingredient's colour on the card filling the wrist view.

    None when no card dominates the view. An ingredient with no patch is left out (not 0): the
    card lists what a serving needs.
    """
    palette = palette_for(list(ingredients))
    labels = label_pixels(wrist, palette)
    white = _mask(labels, palette, WHITE)
    if white.mean() < _KIND_FRACTION["card"]:
        return None
    card = _fill(white)
    counts: dict[str, int] = {}
    for blob in object_blobs(labels, palette, _CARD_MIN_PATCH, region=ndimage.binary_erosion(card, iterations=1)):
        counts[blob.name] = counts.get(blob.name, 0) + 1
    return counts


@dataclass(frozen=True)
class WristReading:
    kind: PlaceKind | None
    objects: list[str]
    recipe: dict[str, int] | None
    largest: Blob | None
    """The largest object blob, for the held-object test."""


def read_wrist(wrist: np.ndarray, palette: Palette, ingredients: Sequence[str]) -> WristReading:
    """What the wrist camera looks at, and which objects it sees there."""
    labels = label_pixels(wrist, palette)
    frac = {name: float(_mask(labels, palette, name).mean()) for name in (DARK, WHITE, BOWL, TABLE)}
    blobs = object_blobs(labels, palette, _WRIST_MIN_OBJECT)
    kind: PlaceKind | None = None
    recipe = None
    if frac[DARK] >= _KIND_FRACTION["box_interior"]:
        kind = "box_interior"
    elif frac[WHITE] >= _KIND_FRACTION["card"]:
        white = _fill(_mask(labels, palette, WHITE))
        kind = "card" if _squareness(white) > 0.9 else "plate"
    elif frac[BOWL] >= _KIND_FRACTION["bowl"]:
        kind = "bowl"
    elif frac[TABLE] >= _KIND_FRACTION["table"]:
        kind = "table"
    if kind == "card":
        recipe = read_recipe(wrist, ingredients)
        blobs = []
    names = list(dict.fromkeys(b.name for b in blobs))
    return WristReading(kind, names, recipe, blobs[0] if blobs else None)
