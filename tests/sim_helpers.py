"""Shared helpers for the simulator tests: small layouts and a skill driver."""

from __future__ import annotations

import numpy as np

from hime.policies.scripted import ScriptedSkillPolicy
from hime.sim.scene import ObjectPlacement, SceneLayout
from hime.sim.world import SimWorld


def small_layout() -> SceneLayout:
    """Three boxes, a plate, the table: a red block hidden in the left box, two toys in the open."""
    return SceneLayout(
        places=["left box", "middle box", "right box", "plate", "table"],
        objects=[
            ObjectPlacement(id="red block", kind="red block", xyz=(0.25, -0.19, 0.0)),
            ObjectPlacement(id="blue ball", kind="blue ball", xyz=(0.43, -0.10, 0.0)),
            ObjectPlacement(id="yellow duck", kind="yellow duck", xyz=(0.42, 0.03, 0.0)),
            ObjectPlacement(id="pink block", kind="pink block"),
        ],
    )


def drive(world: SimWorld, policy: ScriptedSkillPolicy, task: str, max_steps: int = 400,
          execute: int = 5) -> int:
    """Run a policy on one subtask until its motion ends (or max_steps); return the steps taken."""
    steps = 0
    while steps < max_steps:
        chunk = policy.infer(world.observe(), task)
        for action in chunk[:execute]:
            world.act(action)
            steps += 1
        if policy.status in ("finished", "holding"):
            break
    return steps


def state_close(a: np.ndarray, b: np.ndarray, tol: float) -> bool:
    return bool(np.max(np.abs(np.asarray(a) - np.asarray(b))) < tol)
