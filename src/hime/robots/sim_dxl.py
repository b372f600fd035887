"""`--robot sim-dxl`: the simulated arm behind the servo emulator, driven by the real driver.

This is the code path a real WidowX uses, end to end, without an arm: every step the driver
sync-writes goal positions over a pty to the emulated wx250s chain, the emulated servos move
toward them at their profile velocity for one control period, the driver sync-reads the present
positions, and those positions become the MuJoCo arm's joint targets. The policy's state is the
driver's reading (as on hardware); the images come from the simulator's cameras.

The emulator runs on a `ManualClock` advanced one control period per `act()`, so the servo
motion per step is the same whatever the machine's load and whichever clock the runtime uses.
"""

from __future__ import annotations

import logging

import numpy as np

from hime.robots.dxl_emulator import DxlEmulator, ManualClock, build_chain
from hime.robots.dynamixel import BusConfig
from hime.robots.widowx import ArmConfig, ArmState, WidowXArm
from hime.robots.wx250s import TABLES
from hime.schema import Observation
from hime.sim.world import SimWorld

log = logging.getLogger(__name__)

SIM_ARM = ArmConfig(profile_velocity=0, max_step_rad=0.35, gripper_pwm=885, sleep_timeout_s=3.0)
"""Servos at their Velocity Limit (pi rad/s) and the gripper at full PWM, so the emulated arm
keeps up with skills written for the kinematic simulator."""


class SimDxlRobot:
    """A `hime.protocols.Robot`: SimWorld's scene and cameras, the emulator's servos, the real driver."""

    def __init__(self, world: SimWorld, *, arm: ArmConfig = SIM_ARM, latency_timer_ms: float = 100.0,
                 control_period: float | None = None, model: str = "wx250s") -> None:
        self.world = world
        self.camera_names: tuple[str, ...] = tuple(world.camera_names)
        self.period = control_period if control_period is not None else world.control_period
        self.clock = ManualClock()
        self._arm_config = arm
        self._latency = latency_timer_ms
        self._table = TABLES[model]
        self.emulator: DxlEmulator | None = None
        self.arm: WidowXArm | None = None
        self._state: ArmState | None = None

    def connect(self) -> None:
        """Start the world, an emulator whose servos stand where the simulated arm stands, and the driver."""
        self.world.connect()
        if self.arm is not None:
            return
        q = self.world.joints()
        chain = build_chain(self._table, clock=self.clock, pose=[float(v) for v in q[:6]], gripper=float(q[6]))
        self.emulator = DxlEmulator(chain).start()
        arm = WidowXArm(BusConfig(port=self.emulator.port, latency_timer_ms=self._latency), self._arm_config,
                        self._table)
        try:
            arm.connect()
        except BaseException:
            self.emulator.stop()
            self.emulator = None
            raise
        self.arm = arm
        self._state = arm.read_state()

    def _need(self) -> WidowXArm:
        if self.arm is None:
            from hime.errors import RobotError  # only on misuse

            raise RobotError("SimDxlRobot is not connected: call connect() first")
        return self.arm

    def observe(self) -> Observation:
        state = self._need().read_state()
        obs = self.world.observe()
        return Observation(images=obs.images, state=state.vector, step=obs.step, t=obs.t)

    def act(self, action: np.ndarray) -> None:
        arm = self._need()
        assert self.emulator is not None
        before = self.emulator.packets_in
        arm.command(action)
        # the servos must have the new goals before their period of motion starts
        if not self.emulator.wait_packets(before + 1):
            log.warning("emulator did not execute the goal write within 1 s")
        self.clock.advance(self.period)
        self._state = arm.read_state()
        self.world.act(self._state.vector)

    def act_ee_delta(self, dxyz: np.ndarray, drpy: np.ndarray, gripper: float) -> None:
        self.act(self._need().ee_delta_target(dxyz, drpy, gripper))

    def safe(self) -> None:
        """The driver's safe path (sleep pose, torque off) on the emulator, then the world follows."""
        if self.arm is None:
            return
        self.clock.free_run()
        self.arm.safe()
        try:
            self.world.safe()
        except Exception as exc:  # safe() never raises
            log.warning("sim world safe: %s", exc)

    def disconnect(self) -> None:
        try:
            if self.arm is not None:
                self.safe()
                self.arm.bus.close()
        finally:
            self.arm = None
            if self.emulator is not None:
                self.emulator.stop()
                self.emulator = None

    close = disconnect
    """run.py registers `close` for clean-up; the SimWorld itself is closed by its harness."""
