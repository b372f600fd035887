"""Choosing MuJoCo's offscreen GL backend before anything imports mujoco.

`MUJOCO_GL` is read once, at `import mujoco`, so the default (EGL, headless on Mesa) must be set
before the first import anywhere in the process; a user's own setting is respected. When EGL
cannot make a context (no libEGL, no device), `make_renderer` swaps the classic renderer's
context class to OSMesa and retries, and raises one clear RuntimeError when neither works.
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco


def _use_osmesa() -> None:
    """Switch the classic renderer to OSMesa after EGL failed in this process.

    PyOpenGL binds its platform (EGL) when first imported, so its modules are dropped and
    re-imported under PYOPENGL_PLATFORM=osmesa before mujoco's OSMesa context is loaded.
    """
    import importlib

    from mujoco.rendering.classic import gl_context

    os.environ["MUJOCO_GL"] = "osmesa"
    os.environ["PYOPENGL_PLATFORM"] = "osmesa"
    for name in [m for m in sys.modules if m == "OpenGL" or m.startswith(("OpenGL.", "mujoco.osmesa", "mujoco.egl"))]:
        del sys.modules[name]
    osmesa = importlib.import_module("mujoco.osmesa")
    gl_context.GLContext = osmesa.GLContext  # type: ignore[attr-defined]


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A classic renderer on the calling thread (GL contexts belong to the thread that made them)."""
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as first:  # EGL unavailable: any failure type from the GL stack
        if os.environ.get("MUJOCO_GL") == "osmesa":
            raise RuntimeError(f"MuJoCo offscreen rendering failed with MUJOCO_GL=osmesa: {first}") from first
        try:
            _use_osmesa()
            return mujoco.Renderer(model, height, width)
        except Exception as second:
            raise RuntimeError(
                "MuJoCo offscreen rendering is unavailable: EGL failed "
                f"({type(first).__name__}: {first}) and OSMesa failed ({type(second).__name__}: {second}). "
                "Install libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0, or libosmesa6."
            ) from second
