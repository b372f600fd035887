"""`ScriptedSkillPolicy`: the simulator's stand-in for a VLA, behind the same `Policy` protocol.

It keeps its own progress through a skill: the first call with a subtask plans a trajectory
from the arm's measured joints (obs.state) and the table as seen (`SkillView`); later calls with
the same subtask continue it, advancing by the control steps that actually passed since the
last chunk (capped at the chunk it gave, so a runtime that held still does not skip ahead); a
different subtask restarts; `reset()` forgets. A grasp that closed on nothing is retried from the
approach (up to `max_retries`), as a closed-loop policy would. A subtask it cannot parse or
carry out makes it hold still: a VLA given a bad instruction does nothing useful either; it looks
again every `horizon` steps, so an object a human brings later is then picked.
"""

from __future__ import annotations

import logging

import numpy as np

from hime.schema import ACTION_DIM, Observation
from hime.sim import scene, skills
from hime.sim.skills import PickPlace, Skill, SkillView, Trajectory

log = logging.getLogger(__name__)


class ScriptedSkillPolicy:
    """Executes `inspect <place>`, `pick up <obj> from <place> and place it to <place>`, `reset`."""

    def __init__(self, world_knowledge: SkillView, *, horizon: int = 10, max_retries: int = 2,
                 redo_after: int = 60) -> None:
        self.view = world_knowledge
        self.horizon = horizon
        self.max_retries = max_retries
        self.redo_after = redo_after
        self.reset()

    def reset(self) -> None:
        self._task: str | None = None
        self._skill: Skill | None = None
        self._traj: Trajectory | None = None
        self._cursor = 0
        self._last_step: int | None = None
        self._last_len = 0
        self._retries = 0
        self._held_since = 0
        self.status = "idle"
        """idle | running | finished | holding (cannot do this subtask) — for logs and tests."""

    def _key(self, task: str) -> str:
        skill = skills.parse_subtask(task)
        return skills.describe(skill) if skill is not None else skills.normalize(task)

    def _start(self, task: str, obs: Observation) -> None:
        self._task = self._key(task)
        self._skill = skills.parse_subtask(task)
        self._cursor = 0
        self._retries = 0
        self._traj = None
        if self._skill is not None:
            self._traj = skills.plan(self._skill, obs.state[:6], float(obs.state[6]), self.view)
        self.status = "running" if self._traj is not None else "holding"
        self._held_since = obs.step
        if self._traj is None:
            log.info("scripted policy cannot do %r here: holding still", task)

    def infer(self, obs: Observation, task: str) -> np.ndarray:
        state = np.asarray(obs.state, dtype=float).reshape(-1)
        if state.shape != (ACTION_DIM,):
            raise ValueError(f"observation state must have {ACTION_DIM} values, got {state.shape}")
        if self._task is None or self._key(task) != self._task or self._should_redo():
            self._start(task, obs)
        elif self._last_step is not None:
            self._cursor += min(max(obs.step - self._last_step, 0), self._last_len)
        self._last_step = obs.step
        if self._traj is None and self._skill is not None and obs.step - self._held_since >= self.horizon:
            # Still asked for something it could not do: look again (a human may have brought the object).
            self._held_since = obs.step
            self._traj = skills.plan(self._skill, state[:6], float(state[6]), self.view)
            self._cursor = 0
            self.status = "running" if self._traj is not None else "holding"
        if self._traj is None:
            self._last_len = self.horizon
            return np.repeat(state[None, :], self.horizon, axis=0)
        self._maybe_retry(obs)
        acts = self._traj.actions
        idx = np.minimum(np.arange(self._cursor, self._cursor + self.horizon), len(acts) - 1)
        self._last_len = self.horizon
        if self._cursor >= len(acts) - 1:
            self.status = "finished"
        return acts[idx].copy()

    def _should_redo(self) -> bool:
        """Whether a finished pick, asked for again, should start over.

        At once when the object it tried still lies at the source (the grasp failed). Otherwise
        only after `redo_after` idle steps with another such object at the source: the runtime
        keeps sending the current subtask until its Sentry sees it done, so an eager redo would
        pick one too many (the Sentry looks every 10 steps, needs the arm at rest, and misses
        some completions: 60 idle steps give it several looks), but a plan asking for the same pick twice in a row (the second
        tomato) must get it even when the runtime does not call `reset()` between the two.
        """
        traj, skill = self._traj, self._skill
        if self.status != "finished" or traj is None or traj.grasped is None or not isinstance(skill, PickPlace):
            return False
        src = skills.resolve_place(skill.src, self.view)
        if src is None:
            return False
        here = self.view.contents(src)
        if traj.grasped in here:
            return True
        idle = self._cursor - (len(traj.actions) - 1)
        return idle >= self.redo_after and any(scene.kind_of(o) == skill.obj for o in here)

    def _maybe_retry(self, obs: Observation) -> None:
        traj = self._traj
        if traj is None or traj.check_grasp_at is None or self._skill is None:
            return
        if self._cursor < traj.check_grasp_at + 3 or self._cursor > traj.check_grasp_at + 20:
            return
        if self.view.holding() == traj.grasped:
            traj.check_grasp_at = None  # grasp confirmed; no more checks this skill
            return
        if self._retries >= self.max_retries:
            traj.check_grasp_at = None
            return
        self._retries += 1
        log.info("scripted policy: grasp of %s failed, retry %d", traj.grasped, self._retries)
        new = skills.plan(self._skill, obs.state[:6], float(obs.state[6]), self.view)
        if new is not None:
            self._traj, self._cursor = new, 0
