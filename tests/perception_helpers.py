"""Synthetic camera frames for the perception tests, and a JPEG round trip.

The synthetic frames are drawn with the catalog colours under a random shading gradient and
noise, so the colour logic is exercised before (and independently of) the MuJoCo scene.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np
from PIL import Image

from hime.sim import catalog, scene, skills
from hime.sim.perception import INGREDIENTS, TOYS
from hime.sim.scene import ObjectPlacement, SceneLayout
from hime.sim.world import SimWorld, WorldView

SIZE = 224


def jpeg(image: np.ndarray, quality: int = 90) -> np.ndarray:
    """What the stand-in server receives: the client sends frames as JPEG."""
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG", quality=quality)
    return np.asarray(Image.open(io.BytesIO(buf.getvalue())).convert("RGB"))


def _shading(rng: np.random.Generator, lo: float = 0.7, hi: float = 1.05) -> np.ndarray:
    """A smooth brightness field across the image (a light from one side)."""
    a, b = rng.uniform(lo, hi, size=2)
    ramp = np.linspace(a, b, SIZE, dtype=np.float32)
    return ramp[None, :] if rng.random() < 0.5 else ramp[:, None]


def canvas(rgb: tuple[int, int, int]) -> np.ndarray:
    img = np.zeros((SIZE, SIZE, 3), dtype=np.float32)
    img[:] = rgb
    return img


def rect(img: np.ndarray, r0: int, c0: int, r1: int, c1: int, rgb: tuple[int, int, int]) -> None:
    img[r0:r1, c0:c1] = rgb


def disc(img: np.ndarray, row: float, col: float, radius: float, rgb: tuple[int, int, int], shaded: bool = True) -> None:
    """A filled disc; `shaded` darkens it towards one side, like a lit sphere."""
    rr, cc = np.mgrid[0:SIZE, 0:SIZE]
    d2 = (rr - row) ** 2 + (cc - col) ** 2
    inside = d2 <= radius**2
    k = 1.0 - 0.45 * np.clip((rr - row + cc - col) / (2 * radius) + 0.5, 0, 1) if shaded else np.ones(d2.shape)
    img[inside] = (np.asarray(rgb, dtype=np.float32)[None, :] * k[inside][:, None])


def finish(img: np.ndarray, rng: np.random.Generator, noise: float = 3.0, quality: int | None = 90) -> np.ndarray:
    out = img * _shading(rng)[..., None] + rng.normal(0, noise, img.shape)
    out = np.clip(out, 0, 255).astype(np.uint8)
    return jpeg(out, quality) if quality else out


def card_view(recipe: dict[str, int], rng: np.random.Generator, patch: int = 14) -> np.ndarray:
    """A wrist view over the recipe card: one row of square icon patches per ingredient."""
    img = canvas(catalog.TABLE_RGB)
    rect(img, 20, 12, 204, 212, catalog.CARD_RGB)
    for row, (name, n) in enumerate(recipe.items()):
        for j in range(n):
            r0 = 36 + row * (patch + 14)
            c0 = 30 + j * (patch + 12)
            rect(img, r0, c0, r0 + patch, c0 + patch, catalog.OBJECTS[name].rgb)
    return finish(img, rng)


def box_view(content: str | None, rng: np.random.Generator) -> np.ndarray:
    """A wrist view into a box: brown rim, black lining, the hidden object on the floor."""
    img = canvas(catalog.PLACES["left box"].rgb)
    rect(img, 24, 24, 200, 200, catalog.BOX_INTERIOR_RGB)
    if content is not None:
        row, col = rng.uniform(90, 134, size=2)
        kind = catalog.OBJECTS[content]
        if kind.shape == "sphere":
            disc(img, row, col, 26, kind.rgb)
        else:
            rect(img, int(row) - 22, int(col) - 22, int(row) + 22, int(col) + 22, kind.rgb)
    return finish(img, rng)


def plate_view(items: list[str], rng: np.random.Generator) -> np.ndarray:
    """A wrist view over a plate holding objects (shaded spheres/discs)."""
    img = canvas(catalog.TABLE_RGB)
    disc(img, 112, 112, 95, catalog.PLACES["plate"].rgb, shaded=False)
    for k, name in enumerate(items):
        ang = 2 * np.pi * k / max(1, len(items))
        disc(img, 112 + 45 * np.sin(ang), 112 + 45 * np.cos(ang), 20, catalog.OBJECTS[name].rgb)
    return finish(img, rng)


# --------------------------------------------------------------------------------------------
# real renders: small task-like episodes driven by the scripted skills, with the world's truth
#
# The tests may read the simulator's state (it is the oracle that grades perception); the
# perception module itself never does.

TOY_SPOTS = [(x, y) for x in (0.37, 0.42) for y in (-0.10, -0.03, 0.04)]
"""Free table positions in front of the boxes (clear of the plate at y=0.17)."""


@dataclass
class Shot:
    """One rendered frame pair and what was truly there."""

    wrist: np.ndarray
    front: np.ndarray
    subtask: str
    last: bool
    """Final frame of its subtask (the arm at rest after the skill)."""
    held: str | None
    looking_into: str | None
    over: str | None
    """The place under the fingertip (any height), from the world's geometry."""
    at_home: bool
    on_table: dict[str, str]
    """Object kind -> place for objects resting outside boxes and bowls (what the front view can see)."""
    on_table_all: dict[str, set[str]]
    """Object kind -> every such place holding a copy (counting has several of each)."""
    inside: dict[str, list[str]]
    """Box/bowl -> kinds resting in it."""
    recipe: dict[str, int] | None
    places: list[str]


@dataclass
class Episode:
    task: str
    seed: int
    layout: SceneLayout
    subtasks: list[str]
    vocabulary: list[str]
    shots: list[Shot] = field(default_factory=list)
    unplanned: str | None = None
    """The first subtask the skills could not plan (the episode stops there)."""


PLATE_SLOTS = [(-0.025, -0.02), (-0.025, 0.02), (0.005, 0.0)]
"""Copies on an ingredient plate, apart (no pushing) and within reach from the travel height."""


def object_search(seed: int) -> Episode:
    rng = np.random.default_rng(seed)
    boxes = ["left box", "middle box", "right box"]
    kinds = [str(k) for k in rng.choice(TOYS, size=3, replace=False)]
    objs = [
        ObjectPlacement(id=k, kind=k, xyz=(*catalog.PLACES[b].xyz[:2], scene.FLOOR_Z + scene.rest_height(k)))
        for k, b in zip(kinds, boxes, strict=True)
    ]
    pair = [int(i) for i in rng.choice(3, size=2, replace=False)]
    spots = _pick(rng, TOY_SPOTS, 2)
    for i, (x, y) in zip(pair, spots, strict=True):
        k = kinds[i]
        objs.append(ObjectPlacement(id=f"{k}#1", kind=k, xyz=(x, y, scene.rest_height(k) + 0.001)))
    fav = kinds[int(rng.integers(3))]
    subtasks = [f"inspect {b}" for b in boxes]
    subtasks += [f"pick up {kinds[i]} from table and place it to {boxes[i]}" for i in pair]
    subtasks += [f"pick up {fav} from {boxes[kinds.index(fav)]} and place it to plate", "reset"]
    layout = SceneLayout(places=[*boxes, "plate", "table"], objects=objs)
    return Episode("object_search", seed, layout, subtasks, list(TOYS))


def counting(seed: int) -> Episode:
    rng = np.random.default_rng(seed)
    plates = ["left plate", "middle plate", "right plate"]
    ings = [str(k) for k in rng.choice(INGREDIENTS, size=3, replace=False)]
    objs = []
    for ing, plate in zip(ings, plates, strict=True):
        px, py, _ = catalog.PLACES[plate].xyz
        for j, (dx, dy) in enumerate(PLATE_SLOTS):
            objs.append(ObjectPlacement(id=f"{ing}#{j}", kind=ing,
                                        xyz=(px + dx, py + dy, scene.floor_z(plate) + scene.rest_height(ing) + 0.001)))
    n_rows = int(rng.integers(1, 4))
    recipe = {ing: int(rng.integers(1, 4)) for ing in ings[:n_rows]}
    picks = [ing for ing, n in recipe.items() for _ in range(n)][:3]
    subtasks = ["inspect recipe card"]
    subtasks += [f"pick up {ing} from {plates[ings.index(ing)]} and place it to bowl" for ing in picks]
    layout = SceneLayout(places=["recipe card", *plates, "bowl"], objects=objs, recipe=recipe)
    return Episode("counting", seed, layout, subtasks, list(INGREDIENTS))


def rearrangement(seed: int) -> Episode:
    rng = np.random.default_rng(seed)
    spots = ["spot 1", "spot 2", "spot 3", "spot 4"]
    kinds = [str(k) for k in rng.choice(TOYS, size=3, replace=False)]
    where = [str(s) for s in rng.choice(spots, size=3, replace=False)]
    objs = [
        ObjectPlacement(id=k, kind=k, xyz=(*catalog.PLACES[s].xyz[:2], scene.rest_height(k) + 0.001))
        for k, s in zip(kinds, where, strict=True)
    ]
    special = int(rng.integers(3))
    subtasks = [f"pick up {k} from {s} and place it to storage box" for k, s in zip(kinds, where, strict=True)]
    subtasks += [
        f"pick up {k} from storage box and place it to {'plate' if i == special else where[i]}"
        for i, k in enumerate(kinds)
    ]
    layout = SceneLayout(places=[*spots, "storage box", "plate", "table"], objects=objs)
    return Episode("rearrangement", seed, layout, subtasks, list(TOYS))


TASKS = {"object_search": object_search, "counting": counting, "rearrangement": rearrangement}


def _pick(rng: np.random.Generator, items: list, n: int) -> list:
    return [items[i] for i in rng.choice(len(items), size=n, replace=False)]


def _over(world: SimWorld) -> str | None:
    """The place whose footprint holds the fingertip's xy (containers before flat places)."""
    tcp = world.tcp_pose()
    xy = np.asarray(tcp)[:2, 3] if np.ndim(tcp) == 2 else np.asarray(tcp)[:2]
    for name in sorted(world.layout.places, key=lambda n: catalog.PLACES[n].kind == "spot"):
        if name == "table":
            continue
        pl = catalog.PLACES[name]
        if float(np.max(np.abs(xy - np.asarray(pl.xyz[:2])))) <= scene.footprint(name):
            return name
    return None


def _shot(world: SimWorld, ep: Episode, subtask: str, last: bool) -> Shot:
    obs = world.observe()
    on_table: dict[str, str] = {}
    on_table_all: dict[str, set[str]] = {}
    inside: dict[str, list[str]] = {}
    for oid in world.object_ids:
        place = world.place_of(oid)
        if place is None:
            continue
        kind = scene.kind_of(oid)
        if catalog.PLACES[place].kind in ("box", "bowl"):
            inside.setdefault(place, []).append(kind)
        else:
            on_table.setdefault(kind, place)
            on_table_all.setdefault(kind, set()).add(place)
    held = world.holding()
    return Shot(
        wrist=obs.images["wrist"], front=obs.images["front"], subtask=subtask, last=last,
        held=scene.kind_of(held) if held else None, looking_into=world.looking_into(), over=_over(world),
        at_home=world.at_home(), on_table=on_table, on_table_all=on_table_all, inside=inside, recipe=ep.layout.recipe,
        places=list(ep.layout.places),
    )


def run_episode(ep: Episode, stride: int = 8, only: str | None = None) -> Episode:
    """Execute the episode's subtasks with the scripted skills, keeping every `stride`-th frame
    and the last of each subtask; `only` runs just the subtasks starting with it (e.g. "inspect")."""
    world = SimWorld(ep.layout, seed=ep.seed)
    world.connect()
    try:
        ep.shots.append(_shot(world, ep, "start", True))
        for text in ep.subtasks:
            if only is not None and not text.startswith(only):
                continue
            skill = skills.parse_subtask(text)
            assert skill is not None, text
            s = world.joints()
            traj = skills.plan(skill, s[:6], float(s[6]), WorldView(world))
            if traj is None:  # an object rolled out of reach: the rest of the episode is moot
                ep.unplanned = text
                break
            for i, row in enumerate(traj.actions):
                world.act(row)
                if i % stride == stride - 1 and i < len(traj.actions) - 1:
                    ep.shots.append(_shot(world, ep, text, False))
            ep.shots.append(_shot(world, ep, text, True))
    finally:
        world.disconnect()
    return ep
