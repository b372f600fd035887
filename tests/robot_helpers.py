"""Fixtures for the robot tests: the servo emulator on a pty and a driver pointed at it.

The real dynamixel-sdk talks to the emulator; the only test-specific setting is a longer SDK
timeout (`latency_timer_ms=100`), because on this shared 2-core machine a 34 ms default times
out about 1% of transactions under load (see research/dynamixel-widowx.md §5.3).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator

import dynamixel_sdk as sdk
import pytest

from hime.robots.dxl_emulator import DxlEmulator, build_chain
from hime.robots.dynamixel import BusConfig
from hime.robots.widowx import ArmConfig, WidowXArm
from hime.robots.wx250s import WX250S

TEST_LATENCY_MS = 100.0
FAST_ARM = ArmConfig(profile_velocity=0, sleep_timeout_s=3.0)
"""Servos at their Velocity Limit (pi rad/s): the sleep pose is reached in about half a second."""


@pytest.fixture(name="emulator")
def emulator_fixture() -> Iterator[DxlEmulator]:
    with DxlEmulator(build_chain(WX250S)) as emu:
        yield emu


@pytest.fixture(name="arm")
def arm_fixture(emulator: DxlEmulator) -> Iterator[WidowXArm]:
    a = make_arm(emulator.port)
    a.connect()
    try:
        yield a
    finally:
        a.disconnect()


def make_arm(port: str, config: ArmConfig = FAST_ARM) -> WidowXArm:
    return WidowXArm(BusConfig(port=port, latency_timer_ms=TEST_LATENCY_MS), config)


def sdk_port(path: str) -> tuple[sdk.PortHandler, sdk.PacketHandler]:
    """The SDK's own handlers on `path`, with the test timeout (the global the SDK reads at call time)."""
    sdk.port_handler.LATENCY_TIMER = int(TEST_LATENCY_MS)
    port = sdk.PortHandler(path)
    assert port.openPort()
    return port, sdk.PacketHandler(2.0)


def wait_ping(port: sdk.PortHandler, ph: sdk.PacketHandler, dxl_id: int = 1, timeout_s: float = 5.0) -> int:
    """Ping until the emulator answers (a fresh process may not be reading yet)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        model, comm, _ = ph.ping(port, dxl_id)
        if comm == sdk.COMM_SUCCESS:
            return model
    raise AssertionError(f"emulator on {port.port_name} did not answer in {timeout_s} s")


def _default_sigint() -> None:
    # A shell without job control starts background jobs with SIGINT ignored, and children
    # inherit that: Python then installs no KeyboardInterrupt handler and the Ctrl-C these tests
    # send would be lost. A terminal's Ctrl-C reaches a process whose SIGINT is the default.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def spawn(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, preexec_fn=_default_sigint)


def spawn_emulator(*extra: str) -> tuple[subprocess.Popen[str], str]:
    """The emulator CLI in its own process, answering on the device path it printed."""
    proc = spawn("-m", "hime.robots.dxl_emulator", "--model", "wx250s", *extra)
    assert proc.stdout is not None
    path = proc.stdout.readline().strip()
    port, ph = sdk_port(path)
    try:
        wait_ping(port, ph)
    finally:
        port.closePort()
    return proc, path
