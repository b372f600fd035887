"""The MuJoCo tabletop: scene, world (a `Robot`), tasks, scripted skills, oracle and harness.

Importing this package sets `MUJOCO_GL=egl` unless the user chose a backend (see `_gl`).
"""

from hime.sim import _gl as _gl  # noqa: F401  (sets MUJOCO_GL before any mujoco import)
