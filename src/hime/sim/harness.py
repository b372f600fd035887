"""`SimEpisode`: the seam between the runtime and the simulator for one seeded task episode.

The runtime sees a `Robot` (`robot`), a `Policy` (`policy`), the texts the agent may read
(`instruction`, `sentry_criteria`, `tag_examples`), and four calls: `on_step` after every
control step (fires the scripted human's events and returns what the human says),
`progress` (from the world's state), `oracle_next` (the human high-level baseline),
`facts_needed` (for the memory hit rate) and `subtask_done` (ground truth traced beside each
Sentry verdict). Ground truth stays behind this class.
"""

from __future__ import annotations

from hime.policies.scripted import ScriptedSkillPolicy
from hime.sim import oracle, skills
from hime.sim.scene import kind_of
from hime.sim.tasks import make_task
from hime.sim.world import SimWorld, WorldView


class SimEpisode:
    """One seeded task on a connected `SimWorld`, with the scripted policy bound to its view."""

    def __init__(self, task: str, seed: int, *, grasp_failure_rate: float = 0.1, render: bool = True) -> None:
        self.task = make_task(task, seed)
        self.seed = seed
        self.robot = SimWorld(self.task.layout, seed=seed, grasp_failure_rate=grasp_failure_rate, render=render)
        try:
            self.robot.connect()
        except BaseException:
            self.robot.disconnect()  # do not leave the MuJoCo thread behind
            raise
        self.policy = ScriptedSkillPolicy(WorldView(self.robot))
        self.instruction = self.task.instruction
        self.sentry_criteria = self.task.sentry_criteria
        self.tag_examples = self.task.tag_examples
        self.subtasks_total = self.task.total
        self._closed = False
        self._subtask_started = 0

    def on_step(self, step: int) -> list[str]:
        """Fire the human events now due (applying their world changes); return what is said."""
        return self.task.fire_due(self.robot, step)

    def progress(self) -> tuple[int, int]:
        return self.task.progress(self.robot)

    def oracle_next(self) -> str | None:
        return oracle.oracle_next(self.task, self.robot)

    def facts_needed(self) -> list[set[str]] | None:
        """Facts memory must hold to plan the next ground-truth subtask right, or None.

        The next subtask is the first not yet done (in ground-truth order) that can be done now;
        None when it needs no memory (an inspection, a pick of something in plain view) or
        waits on the human, so a Planner is not charged for facts it could not have yet.
        """
        for s in self.task.subtasks:
            if not s.done(self.robot):
                if not s.ready(self.robot):
                    return None
                return [set(f) for f in s.facts] if s.facts else None
        return None

    def subtask_done(self, text: str) -> bool | None:
        """Ground truth for a Sentry verdict on `text` (traced beside it); None if not the grammar.

        Inspect: the wrist camera has looked into the place. Reset: the arm is at home.
        Pick-and-place: the gripper's latest release put an object of that kind at the
        destination and the gripper holds nothing.
        """
        skill = skills.parse_subtask(text)
        if skill is None:
            return None
        world = self.robot
        if isinstance(skill, skills.Reset):
            return world.at_home()
        if isinstance(skill, skills.Inspect):
            return world.inspected(skill.place)
        dst = skills.resolve_place(skill.dst, WorldView(world))
        if dst is None or world.last_release is None or world.holding() is not None:
            return False
        if world.last_release[1] < self._subtask_started:  # released for an earlier, identical subtask
            return False
        obj = world.last_release[0]
        return kind_of(obj) == skill.obj and world.place_of(obj) == dst

    def on_subtask(self, index: int, text: str | None) -> None:
        """The runtime started a new current subtask: later releases count for it."""
        self._subtask_started = self.robot.step

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self.robot.disconnect()

    def __enter__(self) -> SimEpisode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_oracle(ep: SimEpisode, max_steps: int = 1600, execute: int = 5, *, reset_each_item: bool = True) -> int:
    """Drive an episode with the oracle as Planner and a perfect Sentry; return the steps taken.

    The subtask changes when the policy has finished its motion (what a Sentry judging the
    frames would see), so step counts include the skills' full motions, like the paper's.
    With `reset_each_item=False` the policy is reset only when the subtask text changes.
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
            if reset_each_item or nxt != subtask:
                policy.reset()  # a new plan item, even when its text repeats (the second tomato)
            subtask = nxt
    return step
