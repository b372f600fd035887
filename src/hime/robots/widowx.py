"""The WidowX-250 6DOF: the arm on a Dynamixel bus, plus its cameras, as a `hime.protocols.Robot`.

`WidowXArm` is the servo side: bring-up in a safe order, one sync read and one sync write a
tick, clamps on every command, health monitoring, and the safe state (sleep pose, then torque
off). `WidowX` adds the wrist and front cameras. Both are context managers, and any fault the
arm detects (a servo silent, garbled, hurt, hot or under-volted) first puts the arm in the safe
state and then raises with a message naming the servo; later commands are refused until the arm
is connected again, because re-enabling torque on a faulted arm should be a human's decision.

`python -m hime.robots.widowx --port /dev/ttyDXL` checks a real arm (bring-up, a health report,
sleep, torque off); `--wave` also moves the waist gently until Ctrl-C.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hime.errors import RobotError, ServoFault, ServoTimeout
from hime.robots import kinematics
from hime.robots.cameras import CameraConfig, CameraRig
from hime.robots.dynamixel import BusConfig, DxlBus, to_signed
from hime.robots.wx250s import TABLES, ArmTable, MotorSpec, pulse_to_rad, rad_to_pulse
from hime.schema import ACTION_DIM, Observation

log = logging.getLogger(__name__)

# control-table addresses (identical on XM430-W350 and XL430-W250)
A_DRIVE_MODE, A_OPERATING_MODE, A_SECONDARY_ID, A_RETURN_DELAY = 10, 11, 12, 9
A_HOMING_OFFSET, A_TEMP_LIMIT, A_VELOCITY_LIMIT, A_MAX_POS, A_MIN_POS = 20, 31, 44, 48, 52
A_TORQUE, A_HW_ERROR, A_GOAL_PWM, A_PROFILE_ACC, A_PROFILE_VEL, A_GOAL_POS = 64, 70, 100, 108, 112, 116
A_PRESENT, PRESENT_LEN, A_PRESENT_POS = 126, 12, 132  # current/load(2) velocity(4) position(4) + 2 spare, as Interbotix
A_VOLTAGE, HEALTH_LEN = 144, 3  # input voltage(2) temperature(1)
MODE_CODES = {"position": 3, "pwm": 16}
HW_BITS = {0x01: "input voltage out of range", 0x04: "overheating", 0x08: "motor encoder",
           0x10: "electrical shock", 0x20: "overload"}
_FAILED = object()
VELOCITY_UNIT = 0.229 * 2 * math.pi / 60  # rad/s per Present Velocity unit


def describe_hw_error(bits: int) -> str:
    return ", ".join(text for bit, text in HW_BITS.items() if bits & bit) or f"unknown (0x{bits:02x})"


class ArmConfig(BaseModel):
    """Motion limits and health thresholds. Defaults suit a policy streaming targets at 10 Hz."""

    model_config = ConfigDict(extra="forbid")

    profile_velocity: int = Field(100, ge=0)
    """Velocity-based profile, 0.229 rev/min units (100 = 2.4 rad/s); 0 = the Velocity Limit."""
    profile_acceleration: int = Field(20, ge=0)
    max_step_rad: float = Field(0.25, gt=0)
    """Largest joint change one command may ask for, from the last reading (per tick)."""
    limit_margin_rad: float = Field(0.02, ge=0)
    gripper_pwm: int = Field(250, ge=0, le=885)
    """Interbotix range is 150-350 (gripper_pressure 0.5 = 250)."""
    gripper_tolerance: float = Field(0.04, gt=0, lt=0.5)
    temperature_margin_c: int = Field(5, ge=0)
    """Fault when a servo is within this many degrees of its Temperature Limit (before it cuts out)."""
    min_voltage_v: float = Field(10.5, gt=0)
    monitor_every: int = Field(10, ge=1)
    """Ticks between temperature/voltage sweeps (1 s at 10 Hz)."""
    sleep_timeout_s: float = Field(5.0, gt=0)
    sleep_tolerance_rad: float = Field(0.05, gt=0)
    write_eeprom: bool = True
    """Write EEPROM settings (drive mode, shadows, limits) that differ from the table at bring-up."""


class ArmState(BaseModel):
    model_config = ConfigDict(arbitrary_types_allowed=True, frozen=True)

    q: np.ndarray
    """6 arm joints, rad."""
    gripper: float
    """Opening in [0, 1]."""
    velocity: np.ndarray
    """7 velocities (rad/s), gripper last."""
    effort: np.ndarray
    """7 raw Present Current (XM, 2.69 mA) / Present Load (XL, 0.1 %) values."""
    t: float

    @property
    def vector(self) -> np.ndarray:
        return np.append(self.q, self.gripper).astype(np.float64)


class SafeReport(BaseModel):
    """What `safe()` achieved: the tests and the run trace read it."""

    reached_sleep: bool = False
    torque_off: list[int] = Field(default_factory=list)
    unreachable: list[int] = Field(default_factory=list)
    limp: list[int] = Field(default_factory=list)
    reason: str = ""


class WidowXArm:
    """The servo chain of a WidowX as a 7-DOF position-controlled arm."""

    def __init__(self, bus: BusConfig, config: ArmConfig | None = None, table: ArmTable = TABLES["wx250s"]) -> None:
        self.table = table
        self.config = config or ArmConfig()
        self.bus = DxlBus(bus, {m.id: m.name for m in table.motors})
        self.fault: str | None = None
        self.safe_report: SafeReport | None = None
        self.ticks = 0
        self._torque = False
        self._last: ArmState | None = None
        self._gripper_pwm: int | None = None
        self._temp_limits: dict[int, int] = {}
        lo, hi = table.joint_limits()
        klo, khi = kinematics.JOINT_LIMITS[:, 0], kinematics.JOINT_LIMITS[:, 1]
        m = self.config.limit_margin_rad
        self.lower, self.upper = np.maximum(lo, klo) + m, np.minimum(hi, khi) - m
        self._arm_ids = [mo.id for mo in table.arm_joints]
        self._grip = table.motor(table.gripper)
        self._master_ids = [mo.id for mo in table.masters]

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> WidowXArm:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    def connect(self) -> None:
        """Open the port and bring the arm up; on any failure leave it torque-off and closed."""
        try:
            self.bus.open()
            self.bus.run(self._bring_up)
        except BaseException:
            self.safe()
            self.bus.close()
            raise

    def disconnect(self) -> None:
        self.safe()
        self.bus.close()

    # ------------------------------------------------------------------ bring-up
    def _bring_up(self) -> None:
        self.fault, self.safe_report, self._gripper_pwm = None, None, None
        self._ping_all()
        for m in self.table.motors:  # torque off first: EEPROM is writable only then
            self.bus.write(m.id, A_TORQUE, 1, 0)
        self._check_hw_errors([m.id for m in self.table.motors], when="at start-up")
        for m in self.table.motors:
            self._configure_eeprom(m)
            self._temp_limits[m.id] = self.bus.read(m.id, A_TEMP_LIMIT, 1)
        self._calibrate_shadows()
        for m in self.table.masters:  # RAM, after Operating Mode (which resets the profile)
            if m.operating_mode == "position":
                self.bus.write(m.id, A_PROFILE_VEL, 4, self.config.profile_velocity)
                self.bus.write(m.id, A_PROFILE_ACC, 4, self.config.profile_acceleration)
        state = self._read_state()
        # hold where it stands: a goal left over from the last session would make it jump
        self.bus.sync_write(A_GOAL_POS, 4, {i: rad_to_pulse(q) for i, q in zip(self._arm_ids, state.q, strict=True)})
        self._set_gripper_pwm(0)
        for m in self.table.masters:  # base first, then outward; shadows follow their masters
            self.bus.write(m.id, A_TORQUE, 1, 1)
        self._torque = True
        off = [s.id for s in self.table.shadows if self.bus.read(s.id, A_TORQUE, 1) != 1]
        if off:
            raise RobotError(f"shadow servos {off} did not follow their masters' torque: check Secondary ID")
        self._last = self._read_state()
        log.info("%s up on %s: %d servos", self.table.name, self.bus.config.port, len(self.table.motors))

    def _ping_all(self) -> None:
        missing, wrong = [], []
        for m in self.table.motors:
            for attempt in range(3):
                try:
                    model = self.bus.ping(m.id)
                    break
                except ServoTimeout:
                    if attempt == 2:
                        missing.append(m)
            else:
                continue
            if model != m.model_number:
                wrong.append(f"ID {m.id} ({m.name}) is model {model}, expected {m.model} ({m.model_number})")
        if missing:
            names = ", ".join(f"ID {m.id} ({m.name})" for m in missing)
            raise ServoTimeout(f"{self.table.name} on {self.bus.config.port}: no answer from {names} "
                               f"at {self.bus.config.baudrate} baud (power, cable, ID or baud rate?)")
        if wrong:
            raise RobotError("; ".join(wrong))

    def _configure_eeprom(self, m: MotorSpec) -> None:
        want = [(A_RETURN_DELAY, 1, self.table.return_delay_time, "Return_Delay_Time"),
                (A_DRIVE_MODE, 1, m.drive_mode, "Drive_Mode"),
                (A_OPERATING_MODE, 1, MODE_CODES[m.operating_mode], "Operating_Mode"),
                (A_SECONDARY_ID, 1, m.secondary_id, "Secondary_ID"),
                (A_VELOCITY_LIMIT, 4, self.table.velocity_limit, "Velocity_Limit"),
                (A_MAX_POS, 4, m.max_pulse, "Max_Position_Limit"),
                (A_MIN_POS, 4, m.min_pulse, "Min_Position_Limit")]
        for addr, size, value, name in want:
            have = self.bus.read(m.id, addr, size)
            if have == value:
                continue
            if not self.config.write_eeprom:
                raise RobotError(f"{self.bus.who(m.id)}: {name} is {have}, the {self.table.name} table says {value} "
                                 "(set write_eeprom=True to fix it)")
            log.warning("%s: writing %s %s -> %s", self.bus.who(m.id), name, have, value)
            self.bus.write(m.id, addr, size, value)

    def _calibrate_shadows(self) -> None:
        """Make each shadow read what its master reads, so one goal means one angle to both."""
        for s in self.table.shadows:
            assert s.shadow_of is not None
            self.bus.write(s.id, A_HOMING_OFFSET, 4, 0)
            master = self.bus.read(s.shadow_of, A_PRESENT_POS, 4, signed=True)
            shadow = self.bus.read(s.id, A_PRESENT_POS, 4, signed=True)
            self.bus.write(s.id, A_HOMING_OFFSET, 4, master - shadow)

    # ------------------------------------------------------------------ the tick
    def read_state(self) -> ArmState:
        """One sync read of the masters (+ a health sweep every `monitor_every` ticks)."""
        self._refuse_if_faulted()
        return self._guard(self._tick_read)

    def _tick_read(self) -> ArmState:
        state = self._read_state()
        self.ticks += 1
        if self.ticks % self.config.monitor_every == 0:
            self._monitor()
        self._last = state
        return state

    def _read_state(self) -> ArmState:
        data = self.bus.sync_read(self._master_ids, A_PRESENT, PRESENT_LEN)
        if self.bus.alerts:
            self._check_hw_errors(list(self.bus.alerts), when="during motion")
        eff, vel, pos = [], [], []
        for dxl_id in self._master_ids:
            d = data[dxl_id]
            eff.append(to_signed(int.from_bytes(d[0:2], "little"), 2))
            vel.append(to_signed(int.from_bytes(d[2:6], "little"), 4) * VELOCITY_UNIT)
            pos.append(pulse_to_rad(to_signed(int.from_bytes(d[6:10], "little"), 4)))
        opening = self.table.gripper_geometry.theta_to_opening(pos[-1])
        return ArmState(q=np.array(pos[:-1]), gripper=opening, velocity=np.array(vel),
                        effort=np.array(eff, dtype=float), t=time.monotonic())

    def _monitor(self) -> None:
        ids = [m.id for m in self.table.motors]
        data = self.bus.sync_read(ids, A_VOLTAGE, HEALTH_LEN)
        if self.bus.alerts:
            self._check_hw_errors(list(self.bus.alerts), when="in the health sweep")
        for dxl_id, d in data.items():
            volts, temp = int.from_bytes(d[0:2], "little") / 10, d[2]
            limit = self._temp_limits.get(dxl_id, 80) - self.config.temperature_margin_c
            if temp >= limit:
                raise ServoFault(f"{self.bus.who(dxl_id)} is overheating: {temp} °C (stop at {limit} °C)")
            if volts < self.config.min_voltage_v:
                raise ServoFault(f"{self.bus.who(dxl_id)} input voltage low: {volts:.1f} V "
                                 f"(minimum {self.config.min_voltage_v:.1f} V): check the 12 V supply")

    def _check_hw_errors(self, ids: list[int], *, when: str) -> None:
        self.bus.alerts.clear()
        for dxl_id in ids:
            bits = self.bus.read(dxl_id, A_HW_ERROR, 1)
            if bits:
                self.bus.alerts.clear()
                raise ServoFault(f"{self.bus.who(dxl_id)} reports a hardware error {when}: {describe_hw_error(bits)} "
                                 "(the servo may have cut its torque; it needs a reboot or power cycle)")
        self.bus.alerts.clear()

    def command(self, action: np.ndarray) -> np.ndarray:
        """Clamp a 7-vector (6 joints rad, gripper opening) and send it; returns what was sent."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (ACTION_DIM,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {ACTION_DIM} finite numbers (6 joints rad + gripper), got {action!r}")
        self._refuse_if_faulted()
        return self._guard(self._command, a)

    def _command(self, a: np.ndarray) -> np.ndarray:
        if not self._torque:
            raise RobotError(f"{self.table.name} torque is off (safe state): connect() again to move it")
        last = self._last if self._last is not None else self._read_state()
        step = self.config.max_step_rad
        q = np.clip(a[:6], last.q - step, last.q + step)
        q = np.clip(q, self.lower, self.upper)
        self.bus.sync_write(A_GOAL_POS, 4, {i: rad_to_pulse(v) for i, v in zip(self._arm_ids, q, strict=True)})
        grip = float(np.clip(a[6], 0.0, 1.0))
        self._set_gripper_pwm(self._gripper_effort(grip, last.gripper))
        return np.append(q, grip)

    def _gripper_effort(self, target: float, opening: float) -> int:
        """Bang-bang PWM toward the target opening; keep squeezing when asked to close."""
        pwm, tol = self.config.gripper_pwm, self.config.gripper_tolerance
        if target > opening + tol:
            return pwm
        if target < opening - tol or target <= tol:
            return -pwm
        return 0

    def _set_gripper_pwm(self, pwm: int) -> None:
        if pwm != self._gripper_pwm:
            self.bus.write(self._grip.id, A_GOAL_PWM, 2, pwm)
            self._gripper_pwm = pwm

    def ee_delta_target(self, dxyz: np.ndarray, drpy: np.ndarray, gripper: float) -> np.ndarray:
        """Joint action for an end-effector delta from the current pose (same IK as the simulator)."""
        last = self._last if self._last is not None else self.read_state()
        return np.append(kinematics.ee_delta_to_joints(last.q, dxyz, drpy), gripper)

    # ------------------------------------------------------------------ faults and the safe state
    def _refuse_if_faulted(self) -> None:
        if self.fault is not None:
            raise RobotError(f"{self.table.name} stopped after a fault ({self.fault}); connect() again to resume")

    def _guard(self, fn: Any, *args: Any) -> Any:
        try:
            return self.bus.run(fn, *args)
        except RobotError as exc:
            self.fault = str(exc)
            log.error("%s fault: %s; going to the safe state", self.table.name, exc)
            self.safe(reason=str(exc))
            raise

    def safe(self, reason: str = "") -> SafeReport:
        """Sleep pose, then torque off on every servo. Idempotent; never raises."""
        if self.safe_report is not None and not self._torque:
            return self.safe_report
        if not self.bus.is_open:
            return self.safe_report or SafeReport(reason="bus not open")
        try:
            self.safe_report = self.bus.run(self._safe, reason)
        except BaseException as exc:  # the safe path must not raise
            log.error("safe state on %s incomplete: %r", self.bus.config.port, exc)
            self.safe_report = SafeReport(reason=f"{reason}; safe() failed: {exc!r}")
        self._torque = False
        return self.safe_report

    def _safe(self, reason: str) -> SafeReport:
        report = SafeReport(reason=reason)
        dead: set[int] = set()

        def attempt(dxl_id: int, fn: Any, *args: Any) -> Any:
            """Run one step of the safe path; a servo that fails to answer is skipped afterwards."""
            if dxl_id in dead:
                return _FAILED
            try:
                return fn(*args)
            except RobotError as exc:
                if isinstance(exc, ServoTimeout) or "I/O" in str(exc):
                    dead.add(dxl_id)
                log.warning("safe state: %s", exc)
                return _FAILED

        if self._torque:
            attempt(self._grip.id, self.bus.write, self._grip.id, A_GOAL_PWM, 2, 0)
            goals = {i: rad_to_pulse(q) for i, q in zip(self._arm_ids, np.clip(self.table.sleep, self.lower, self.upper),
                                                         strict=True)}
            attempt(-1, self.bus.sync_write, A_GOAL_POS, 4, goals)
            limp = [i for i in goals if attempt(i, self.bus.read, i, A_TORQUE, 1) == 0]
            report.limp = limp  # torque already cut by the servo itself (hardware shutdown)
            try:
                reached = self._wait_sleep({i: g for i, g in goals.items() if i not in limp}, attempt, dead)
                report.reached_sleep = reached and not limp
            except Exception as exc:  # whatever happens, torque still goes off below
                log.error("safe state: waiting for the sleep pose failed: %r", exc)
        for m in self.table.motors:
            if attempt(m.id, self.bus.write, m.id, A_TORQUE, 1, 0) is not _FAILED:
                report.torque_off.append(m.id)
        report.unreachable = sorted(i for i in dead if i > 0)
        self._torque = False
        self.bus.alerts.clear()
        log.info("%s safe: sleep %s, torque off %s, unreachable %s", self.table.name, report.reached_sleep,
                 report.torque_off, report.unreachable)
        return report

    def _present_pulse(self, dxl_id: int) -> int:
        return self.bus.read(dxl_id, A_PRESENT_POS, 4, signed=True)

    def _wait_sleep(self, goals: dict[int, int], attempt: Any, dead: set[int]) -> bool:
        tol = self.config.sleep_tolerance_rad
        deadline = time.monotonic() + self.config.sleep_timeout_s
        while time.monotonic() < deadline:
            if -1 in dead:
                return False
            far = False
            for dxl_id, goal in goals.items():
                pos = attempt(dxl_id, self._present_pulse, dxl_id)
                if pos is not _FAILED and abs(pulse_to_rad(pos) - pulse_to_rad(goal)) > tol:
                    far = True
            if not far:
                return not any(i in dead for i in goals)
            time.sleep(0.05)
        return False


class WidowXConfig(BaseModel):
    """Everything `--robot widowx` needs; loadable from the run's TOML config."""

    model_config = ConfigDict(extra="forbid")

    port: str = "/dev/ttyDXL"
    model: str = "wx250s"
    bus: dict[str, Any] = Field(default_factory=dict)
    """Extra BusConfig fields (latency_timer_ms, retries, fast_read, baudrate)."""
    arm: ArmConfig = ArmConfig()
    cameras: dict[str, CameraConfig] = Field(default_factory=lambda: {
        "wrist": CameraConfig(kind="opencv", device="/dev/video0"),
        "front": CameraConfig(kind="realsense"),
    })
    image_size: int = 224


class WidowX:
    """A `hime.protocols.Robot`: the arm plus its cameras ("front" and "wrist", 224x224 RGB)."""

    def __init__(self, config: WidowXConfig | None = None, *, cameras: CameraRig | None = None) -> None:
        self.config = config or WidowXConfig()
        self.arm = WidowXArm(BusConfig(port=self.config.port, **self.config.bus), self.config.arm,
                             TABLES[self.config.model])
        self._rig = cameras
        self.camera_names: tuple[str, ...] = tuple(cameras.names if cameras else self.config.cameras)
        self._step = 0

    def __enter__(self) -> WidowX:
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.disconnect()

    def connect(self) -> None:
        if self._rig is None:
            self._rig = CameraRig.open(self.config.cameras, self.config.image_size)
        try:
            self.arm.connect()
        except BaseException:
            self._rig.close()
            raise

    def observe(self) -> Observation:
        state = self.arm.read_state()
        if self._rig is None:
            raise RobotError("WidowX.observe() before connect()")
        try:
            images = self._rig.images()
        except RobotError as exc:
            self.arm.fault = str(exc)
            self.arm.safe(reason=str(exc))
            raise
        self._step += 1
        return Observation(images=images, state=state.vector, step=self._step, t=state.t)

    def act(self, action: np.ndarray) -> None:
        self.arm.command(action)

    def safe(self) -> None:
        self.arm.safe()

    def disconnect(self) -> None:
        try:
            self.arm.disconnect()
        finally:
            if self._rig is not None:
                self._rig.close()


def main(argv: list[str] | None = None) -> int:
    """Check a real (or emulated) arm: bring-up, health, optional waist wave, sleep, torque off."""
    ap = argparse.ArgumentParser(prog="python -m hime.robots.widowx")
    ap.add_argument("--port", default="/dev/ttyDXL")
    ap.add_argument("--latency-ms", type=float, default=16.0)
    ap.add_argument("--wave", action="store_true", help="sway the waist ±0.3 rad at 10 Hz until Ctrl-C")
    ap.add_argument("--seconds", type=float, default=0.0, help="with --wave, stop after this long (0 = forever)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    arm = WidowXArm(BusConfig(port=args.port, latency_timer_ms=args.latency_ms))
    try:
        with arm:
            s = arm.read_state()
            print(f"up: q={np.round(s.q, 3).tolist()} gripper={s.gripper:.2f}", flush=True)
            t0 = time.monotonic()
            home = s.q.copy()
            while args.wave and (not args.seconds or time.monotonic() - t0 < args.seconds):
                target = home.copy()
                target[0] += 0.3 * math.sin(time.monotonic() - t0)
                arm.command(np.append(target, 0.5))
                arm.read_state()
                print(f"moving tick {arm.ticks}", flush=True)
                time.sleep(0.1)
    except KeyboardInterrupt:
        print(f"interrupted: {arm.safe_report}", flush=True)
        return 130
    except RobotError as exc:
        print(f"fault: {exc}", file=sys.stderr, flush=True)
        return 1
    print(f"done: {arm.safe_report}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
