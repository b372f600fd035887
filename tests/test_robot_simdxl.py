"""sim-dxl: the MuJoCo arm behind the emulated servo chain, driven by the real driver over a pty."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from hime.robots import kinematics
from hime.robots.sim_dxl import SimDxlRobot
from hime.sim.scene import SceneLayout
from hime.sim.world import SimWorld

VMAX_STEP = 131 * 0.229 * 2 * math.pi / 60 * 0.1
"""How far a servo at its Velocity Limit (131 units, no profile) moves in one 0.1 s step."""


@pytest.fixture
def robot():
    world = SimWorld(SceneLayout(places=["left box", "recipe card"]), render=True)
    r = SimDxlRobot(world)
    r.connect()
    try:
        yield r
    finally:
        r.close()
        world.disconnect()


def test_steps_go_through_the_bus_and_the_world_follows_the_servos(robot: SimDxlRobot) -> None:
    emu = robot.emulator
    assert emu is not None
    obs = robot.observe()
    assert {k: v.shape for k, v in obs.images.items()} == {"front": (224, 224, 3), "wrist": (224, 224, 3)}
    assert np.allclose(obs.state[:6], kinematics.HOME_Q, atol=0.003)  # emulator started where the world stands
    packets = emu.packets_in
    target = obs.state.copy()
    target[0] += 0.2  # reachable within one step
    target[1] += 0.34  # more than the speed the servos have in one period
    robot.act(target)
    after = robot.observe().state
    assert after[0] == pytest.approx(target[0], abs=0.003)
    assert after[1] - obs.state[1] == pytest.approx(VMAX_STEP, abs=0.01)
    assert emu.packets_in - packets >= 3  # sync write, sync read (act), sync read (observe)
    for _ in range(10):
        robot.act(target)
    final = robot.observe().state
    world_q = robot.world.joints()
    assert np.allclose(final[:6], target[:6], atol=0.003)
    assert np.allclose(world_q[:6], final[:6], atol=0.05)  # MuJoCo tracks the servo positions


def test_gripper_and_safe_state_over_the_bus(robot: SimDxlRobot) -> None:
    emu = robot.emulator
    assert emu is not None
    q = robot.observe().state
    for _ in range(8):
        robot.act(np.append(q[:6], 0.0))
    closed = robot.observe().state[6]
    assert closed < 0.1 and robot.world.joints()[6] < 0.2
    robot.safe()
    assert [emu.value(i, "torque_enable") for i in range(1, 10)] == [0] * 9
    assert robot.arm is not None and robot.arm.safe_report is not None and robot.arm.safe_report.reached_sleep
    assert np.allclose(robot.world.joints()[:6], kinematics.SLEEP_Q, atol=0.1)
