"""The WidowX driver (real dynamixel-sdk) against the emulated wx250s chain."""

from __future__ import annotations

import asyncio
import signal
import time

import numpy as np
import pytest

from hime.errors import RobotError, ServoFault, ServoTimeout
from hime.robots.dxl_emulator import DxlEmulator, build_chain
from hime.robots.dynamixel import BusConfig
from hime.robots.widowx import WidowXArm
from hime.robots.wx250s import WX250S, pulse_to_rad, rad_to_pulse
from robot_helpers import (  # noqa: F401 - fixtures by name
    FAST_ARM,
    arm_fixture,
    emulator_fixture,
    make_arm,
    sdk_port,
    spawn,
    spawn_emulator,
)

ALL_IDS = [m.id for m in WX250S.motors]
SLEEP = np.array(WX250S.sleep)


def torques(emu: DxlEmulator) -> list[int]:
    return [emu.value(i, "torque_enable") for i in ALL_IDS]


def test_bring_up_configures_calibrates_and_holds_position(emulator: DxlEmulator) -> None:
    before = {i: emulator.value(i, "present_position") for i in ALL_IDS}
    arm = make_arm(emulator.port)
    arm.connect()
    try:
        assert torques(emulator) == [1] * 9
        assert emulator.value(9, "operating_mode") == 16 and emulator.value(2, "operating_mode") == 3
        assert emulator.value(9, "goal_pwm") == 0
        for shadow, master in ((3, 2), (5, 4)):  # homing offsets make each shadow read its master
            assert emulator.value(shadow, "present_position") == emulator.value(master, "present_position")
            assert emulator.value(shadow, "homing_offset") == before[master] - before[shadow]
        for i in (1, 2, 4, 6, 7, 8):  # goal = present before torque on: no jump
            assert emulator.value(i, "goal_position") == before[i]
        state = arm.read_state()
        assert np.allclose(state.q, SLEEP, atol=0.003)
        assert state.vector.shape == (7,) and 0.45 < state.gripper < 0.55
    finally:
        arm.disconnect()
    assert torques(emulator) == [0] * 9


def test_bring_up_writes_a_factory_eeprom_to_the_table_or_refuses_when_told() -> None:
    with DxlEmulator(build_chain(WX250S, configured=False)) as emu:
        strict = make_arm(emu.port, FAST_ARM.model_copy(update={"write_eeprom": False}))
        with pytest.raises(RobotError, match=r"ID 1 \(waist\): Return_Delay_Time is 250, the wx250s table says 0"):
            strict.connect()
        arm = make_arm(emu.port)
        arm.connect()
        try:
            assert [emu.value(i, "secondary_id") for i in (3, 5)] == [2, 4]
            assert [emu.value(i, "drive_mode") for i in (3, 5, 7)] == [1, 1, 1]
            assert (emu.value(2, "min_position_limit"), emu.value(2, "max_position_limit")) == (819, 3345)
            assert torques(emu) == [1] * 9
        finally:
            arm.disconnect()


def test_bring_up_names_a_missing_servo_and_leaves_torque_off(emulator: DxlEmulator) -> None:
    emulator.inject("silent", 7)
    arm = make_arm(emulator.port)
    with pytest.raises(ServoTimeout, match=r"ID 7 \(wrist_angle\)"):
        arm.connect()
    assert [t for i, t in zip(ALL_IDS, torques(emulator), strict=True) if i != 7] == [0] * 8


def test_commands_are_clamped_to_limits_and_step_size(arm: WidowXArm, emulator: DxlEmulator) -> None:
    q = arm.read_state().q
    sent = arm.command(np.array([3.0, -1.8, 1.55, 0.0, 0.8, 0.0, 1.0]))
    assert sent[0] == pytest.approx(q[0] + arm.config.max_step_rad)  # one step only
    assert pulse_to_rad(emulator.value(1, "goal_position")) == pytest.approx(sent[0], abs=0.002)
    deadline = time.monotonic() + 8
    while time.monotonic() < deadline and arm.read_state().q[1] < arm.upper[1] - 0.01:
        arm.command(np.array([0.0, 5.0, 1.55, 0.0, 0.8, 0.0, 1.0]))
        time.sleep(0.02)
    assert emulator.value(2, "goal_position") <= WX250S.motor("shoulder").max_pulse
    assert pulse_to_rad(emulator.value(2, "goal_position")) == pytest.approx(arm.upper[1], abs=0.002)
    with pytest.raises(ValueError, match="7 finite"):
        arm.command(np.array([0.0] * 6 + [np.nan]))
    with pytest.raises(ValueError):
        arm.command(np.zeros(6))
    arm.command(arm.read_state().vector)  # a bad action is refused, the arm keeps working
    assert arm.fault is None


def test_gripper_runs_in_pwm_toward_the_target_opening(arm: WidowXArm, emulator: DxlEmulator) -> None:
    q = arm.read_state().q
    arm.command(np.append(q, 1.0))
    assert emulator.value(9, "goal_pwm") == arm.config.gripper_pwm
    deadline = time.monotonic() + 5
    while arm.read_state().gripper < 0.95 and time.monotonic() < deadline:
        arm.command(np.append(q, 1.0))
        time.sleep(0.05)
    assert arm.read_state().gripper >= 0.95
    arm.command(np.append(q, 0.0))
    assert emulator.value(9, "goal_pwm") == -arm.config.gripper_pwm


FAULTS = [
    ("silent", ServoTimeout, r"ID 4 \(elbow\) did not answer"),
    ("corrupt", ServoTimeout, r"ID 4 \(elbow\) sent corrupted replies"),
    ("hw_error", ServoFault, r"ID 4 \(elbow\) reports a hardware error.*overload"),
    ("overheat", ServoFault, r"ID 4 \(elbow\).*overheating"),
    ("low_voltage", ServoFault, r"ID 4 \(elbow\).*(input voltage|voltage low)"),
]


@pytest.mark.parametrize(("fault", "exc", "message"), FAULTS, ids=[f[0] for f in FAULTS])
def test_every_fault_ends_in_the_safe_state_with_a_clear_message(
        arm: WidowXArm, emulator: DxlEmulator, fault: str, exc: type[Exception], message: str) -> None:
    q = arm.read_state().q
    target = q + np.array([0.4, 0.3, -0.3, 0.0, -0.2, 0.0])
    for _ in range(3):  # mid-motion
        arm.command(np.append(target, 0.5))
        time.sleep(0.05)
        arm.read_state()
    emulator.inject(fault, 4)  # type: ignore[arg-type]
    with pytest.raises(exc, match=message):
        for _ in range(2 * arm.config.monitor_every):
            arm.read_state()
            arm.command(np.append(target, 0.5))
    report = arm.safe_report
    assert report is not None and arm.fault is not None
    reachable = [i for i in ALL_IDS if not (i == 4 and fault in ("silent", "corrupt"))]
    for i in reachable:
        assert emulator.servo(i).get("torque_enable") == 0, f"ID {i} still has torque"
    if fault in ("silent",):
        assert 4 in report.unreachable
    for i in (1, 2, 6, 7):  # the healthy joints went to the sleep pose before torque off
        assert pulse_to_rad(emulator.value(i, "present_position")) == pytest.approx(
            WX250S.sleep[[1, 2, 4, 6, 7, 8].index(i)], abs=0.06)
    with pytest.raises(RobotError, match="stopped after a fault"):
        arm.command(np.append(target, 0.5))
    assert arm.safe() is report  # idempotent


@pytest.mark.parametrize(("attr", "value", "message"), [
    ("temperature", 76, r"ID 6 \(forearm_roll\) is overheating: 76 °C \(stop at 75 °C\)"),
    ("voltage", 100, r"ID 6 \(forearm_roll\) input voltage low: 10\.0 V"),
])
def test_health_sweep_stops_before_the_servo_cuts_out(
        arm: WidowXArm, emulator: DxlEmulator, attr: str, value: int, message: str) -> None:
    """Warm or under-volted but within the servo's own limits: no Alert bit, the driver's sweep catches it."""
    setattr(emulator.servo(6), attr, value)
    with pytest.raises(ServoFault, match=message):
        for _ in range(arm.config.monitor_every + 1):
            arm.read_state()
    assert emulator.value(6, "hardware_error_status") == 0
    assert torques(emulator) == [0] * 9


def test_safe_never_raises_when_the_port_is_gone(arm: WidowXArm, emulator: DxlEmulator) -> None:
    emulator.stop()
    with pytest.raises(RobotError, match="I/O"):
        arm.read_state()
    arm.safe()
    arm.safe()
    arm.disconnect()


def test_reconnect_after_a_fault_clears_it(emulator: DxlEmulator) -> None:
    arm = make_arm(emulator.port)
    arm.connect()
    emulator.inject("silent", 8)
    with pytest.raises(ServoTimeout):
        arm.read_state()
    emulator.clear_faults()
    arm.bus.close()
    arm = make_arm(emulator.port)
    arm.connect()
    assert arm.fault is None and torques(emulator) == [1] * 9
    arm.disconnect()


@pytest.mark.slow
async def test_sixty_seconds_at_10hz_with_zero_timeouts() -> None:
    """The runtime's pattern: asyncio at absolute deadlines, blocking calls in worker threads.

    The emulator runs in its own process, as a real bus would, and the SDK timeout allows for
    this shared machine's scheduling stalls (up to ~150 ms measured): a timeout here would be a
    lost or misframed packet, which is what the test is for.
    """
    emu, path = spawn_emulator()
    try:
        arm = WidowXArm(BusConfig(port=path, latency_timer_ms=250.0), FAST_ARM)
        arm.connect()
        try:
            q0 = arm.read_state().q
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            errors = []
            for k in range(600):
                target = q0.copy()
                target[0] += 0.4 * np.sin(2 * np.pi * k / 100)
                target[4] += 0.2 * np.sin(2 * np.pi * k / 70)
                state = await asyncio.to_thread(arm.read_state)
                errors.append(abs(state.q[0] - (q0[0] + 0.4 * np.sin(2 * np.pi * (k - 1) / 100))))
                await asyncio.to_thread(arm.command, np.append(target, 0.5))
                await asyncio.sleep(max(t0 + (k + 1) * 0.1 - loop.time(), 0))
            stats = arm.bus.stats
            assert (stats.timeouts, stats.retries, stats.corrupt) == (0, 0, 0), stats
            assert arm.ticks == 601 and arm.fault is None  # 600 + the first reading
            assert np.median(errors[10:]) < 0.06  # the waist tracks a 0.25 rad/s sway
            assert loop.time() - t0 == pytest.approx(60.0, abs=2.0)
        finally:
            arm.disconnect()
        assert arm.safe_report is not None and arm.safe_report.torque_off == ALL_IDS
    finally:
        emu.send_signal(signal.SIGINT)
        emu.wait(timeout=10)


def test_ctrl_c_mid_motion_leaves_torque_off() -> None:
    """Two processes as on a real setup: the bus (emulator) and the driver, interrupted by SIGINT."""
    emu, path = spawn_emulator("--pose", "home")
    drv = None
    try:
        drv = spawn("-m", "hime.robots.widowx", "--port", path, "--latency-ms", "100", "--wave")
        assert drv.stdout is not None
        for line in drv.stdout:
            if line.startswith("moving tick 5"):
                break
        drv.send_signal(signal.SIGINT)
        out, err = drv.communicate(timeout=20)
        assert drv.returncode == 130, err
        assert "interrupted" in out and "torque_off=[1, 2, 3, 4, 5, 6, 7, 8, 9]" in out
        port, ph = sdk_port(path)
        assert [ph.read1ByteTxRx(port, i, 64)[0] for i in ALL_IDS] == [0] * 9
        q = [pulse_to_rad(ph.read4ByteTxRx(port, i, 132)[0]) for i in (1, 2, 4, 6, 7, 8)]
        assert np.allclose(q, SLEEP, atol=0.06)  # it folded to the sleep pose first
        port.closePort()
    finally:
        for p in (drv, emu):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(timeout=5)
                except Exception:
                    p.kill()
    assert rad_to_pulse(0.0) == 2048

