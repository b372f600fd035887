"""Keyframe files of memory records, named by content hash under the run directory.

A content name makes saving idempotent (the same frame chosen by two records is one file) and
lets a crashed write be retried without duplicates; the memory deletes a file only when no live
record refers to it any more (`collect`), so two records may share one keyframe safely.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from PIL import Image

SUFFIXES = (".png", ".jpg", ".jpeg")


class ImageDir:
    """PNG files (lossless, so the hash names the pixels the model saw) in one directory."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def save_array(self, image: np.ndarray) -> tuple[Path, bool]:
        """Write `image` (HxWx3 uint8) as `<sha256[:20]>.png`; returns (path, newly written)."""
        arr = np.ascontiguousarray(image)
        if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] not in (3, 4):
            raise ValueError(f"a keyframe must be HxWx3 uint8, got {arr.dtype} {arr.shape}")
        digest = hashlib.sha256(repr(arr.shape).encode() + arr.tobytes()).hexdigest()[:20]
        path = self.root / f"{digest}.png"
        if path.exists():
            return path, False
        self.root.mkdir(parents=True, exist_ok=True)
        self._atomic_write(path, lambda f: Image.fromarray(arr).save(f, format="PNG", compress_level=1))
        return path, True

    def import_file(self, source: str | Path) -> tuple[Path, bool]:
        """Copy an existing image file in (content-named), so deleting it later never touches
        a file the memory does not own. A file already inside the directory is used as is."""
        src = Path(source)
        if not src.is_file():
            raise FileNotFoundError(f"image file {src} does not exist")
        if src.suffix.lower() not in SUFFIXES:
            raise ValueError(f"image {src} is not PNG or JPEG")
        if self.owns(src):
            return src.resolve(), False
        data = src.read_bytes()
        digest = hashlib.sha256(data).hexdigest()[:20]
        path = self.root / f"{digest}{src.suffix.lower()}"
        if path.exists():
            return path, False
        self.root.mkdir(parents=True, exist_ok=True)
        self._atomic_write(path, lambda f: f.write(data))
        return path, True

    def owns(self, path: str | Path) -> bool:
        p = Path(path).resolve()
        return p.parent == self.root.resolve() and p.suffix.lower() in SUFFIXES

    def resolve(self, stored: str) -> Path:
        """The stored path, or the same name here if the run directory was moved."""
        p = Path(stored)
        return p if p.exists() else self.root / p.name

    def collect(self, candidates: Iterable[str], still_used: set[str]) -> list[Path]:
        """Delete candidate files this directory owns that no live record uses; returns them."""
        removed = []
        for stored in candidates:
            path = self.resolve(stored)
            if path.name in still_used or not self.owns(path):
                continue
            try:
                path.unlink()
                removed.append(path)
            except FileNotFoundError:
                pass
        return removed

    def discard(self, paths: Iterable[Path]) -> None:
        """Remove files written for a batch that was then not applied."""
        for p in paths:
            p.unlink(missing_ok=True)

    def _atomic_write(self, path: Path, write) -> None:
        fd, tmp = tempfile.mkstemp(dir=self.root, prefix=".tmp-", suffix=path.suffix)
        try:
            with os.fdopen(fd, "wb") as f:
                write(f)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise


def load(path: str | Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))
