"""The MuJoCo tabletop: scene, world (a `Robot`), tasks, scripted skills, oracle and harness.

Importing the package only sets `MUJOCO_GL=egl` unless the user chose a backend (MuJoCo reads it
once, at its own import); mujoco itself is imported by the modules that need it, so the
catalog, tasks and the stand-in VLM's perception load without it.
"""

import os as _os

_os.environ.setdefault("MUJOCO_GL", "egl")
