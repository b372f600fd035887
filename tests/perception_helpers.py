"""Synthetic camera frames for the perception tests, and a JPEG round trip.

The synthetic frames are drawn with the catalog colours under a random shading gradient and
noise, so the colour logic is exercised before (and independently of) the MuJoCo scene.
"""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

from hime.sim import catalog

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
