"""`SimEpisode`: the seam between the runtime and the simulator for one seeded task episode.

The runtime sees a `Robot` (`robot`), a `Policy` (`policy`), the texts the agent may read
(`instruction`, `sentry_criteria`, `tag_examples`), and four calls: `on_step` after every
control step (fires the scripted human's events and returns what the human says),
`progress` (from the world's state), `oracle_next` (the human high-level baseline) and
`facts_needed` (for the memory hit rate). Ground truth stays behind this class.
"""

from __future__ import annotations

from hime.policies.scripted import ScriptedSkillPolicy
from hime.sim import oracle
from hime.sim.tasks import make_task
from hime.sim.world import SimWorld, WorldView


class SimEpisode:
    def __init__(self, task: str, seed: int, *, grasp_failure_rate: float = 0.1, render: bool = True) -> None:
        self.task = make_task(task, seed)
        self.seed = seed
        self.robot = SimWorld(self.task.layout, seed=seed, grasp_failure_rate=grasp_failure_rate, render=render)
        self.robot.connect()
        self.policy = ScriptedSkillPolicy(WorldView(self.robot))
        self.instruction = self.task.instruction
        self.sentry_criteria = self.task.sentry_criteria
        self.tag_examples = self.task.tag_examples
        self.subtasks_total = self.task.total
        self._closed = False

    def on_step(self, step: int) -> list[str]:
        """Fire the human events now due (applying their world changes); return what is said."""
        return self.task.fire_due(self.robot, step)

    def progress(self) -> tuple[int, int]:
        return self.task.progress(self.robot)

    def oracle_next(self) -> str | None:
        return oracle.oracle_next(self.task, self.robot)

    def facts_needed(self) -> list[set[str]] | None:
        """Facts for the first not-yet-done ground-truth subtask that depends on memory."""
        for s in self.task.subtasks:
            if not s.done(self.robot) and s.facts:
                return [set(f) for f in s.facts]
        return None

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.robot.disconnect()

    def __enter__(self) -> SimEpisode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_oracle(ep: SimEpisode, max_steps: int = 1600, execute: int = 5) -> int:
    """Drive an episode with the oracle as Planner and a perfect Sentry; return the steps taken.

    The subtask changes when the policy has finished its motion (what a Sentry judging the
    frames would see), so step counts include the skills' full motions, like the paper's.
    """
    robot, policy = ep.robot, ep.policy
    subtask = ep.oracle_next()
    step = 0
    while subtask is not None and step < max_steps:
        obs = robot.observe()
        chunk = policy.infer(obs, subtask)
        for action in chunk[:execute]:
            robot.act(action)
            step += 1
            ep.on_step(step)
        if policy.status in ("finished", "holding"):
            nxt = ep.oracle_next()
            if nxt == subtask and policy.status == "holding":
                policy.reset()
            subtask = nxt
    return step
