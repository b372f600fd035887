"""One WidowX control cycle over the emulated bus, beside the 1 Mbps wire-time floor.

A cycle is what the driver does each 10 Hz tick: one SYNC_READ of 12 bytes at address 126
(current/load, velocity, position) from the 7 masters [1,2,4,6,7,8,9] and one SYNC_WRITE of Goal
Position to them. The floor is the bytes of exactly those packets (instruction, 7 status replies,
the write; stuffing included) at 10 bits a byte on a 1 Mbps wire with Return Delay 0: what a real
U2D2 bus cannot beat, before USB turnaround (about 1 ms a direction at latency_timer=1).

Measured: the real dynamixel-sdk and the project's driver against the emulator on a pty, with the
emulator (a) in a thread, (b) in its own process, (c) in a thread holding each reply for its wire
time. Also the driver's whole tick (`read_state` + `command`, with clamps and conversions).

    .venv/bin/python benchmarks/bus.py [--cycles 500]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

import numpy as np

from hime.robots.dxl_emulator import DxlEmulator, build_chain, instruction_packet, status_packet
from hime.robots.dynamixel import BusConfig, DxlBus
from hime.robots.widowx import A_GOAL_POS, A_PRESENT, PRESENT_LEN, ArmConfig, WidowXArm
from hime.robots.wx250s import WX250S

MASTERS = [m.id for m in WX250S.masters]
BAUD = 1_000_000


def wire_floor_ms(fast: bool = False) -> tuple[float, int]:
    """Wire time of one cycle at 1 Mbps from the packets' actual bytes."""
    addr = A_PRESENT.to_bytes(2, "little") + PRESENT_LEN.to_bytes(2, "little")
    read = instruction_packet(0xFE, 0x8A if fast else 0x82, addr + bytes(MASTERS))
    if fast:
        replies = 8 + sum(PRESENT_LEN + 4 for _ in MASTERS)  # header..INST, then ERR ID DATA CRC blocks
    else:
        replies = sum(len(status_packet(i, 0, bytes(PRESENT_LEN))) for i in MASTERS)
    params = A_GOAL_POS.to_bytes(2, "little") + (4).to_bytes(2, "little")
    params += b"".join(bytes([i]) + (2048).to_bytes(4, "little") for i in MASTERS)
    write = instruction_packet(0xFE, 0x83, params)
    nbytes = len(read) + replies + len(write)
    return nbytes * 10 / BAUD * 1000, nbytes


def stats(samples: list[float]) -> str:
    s = sorted(samples)
    p = lambda q: s[min(int(q * len(s)), len(s) - 1)]  # noqa: E731
    return f"median {statistics.median(s):6.3f} ms   p90 {p(0.9):6.3f}   p99 {p(0.99):6.3f}   max {s[-1]:7.3f}"


def bus_cycles(port: str, n: int, fast: bool = False) -> list[float]:
    bus = DxlBus(BusConfig(port=port, latency_timer_ms=100.0, fast_read=fast))
    bus.open()
    data = bus.sync_read(MASTERS, A_PRESENT, PRESENT_LEN)
    goals = {i: int.from_bytes(data[i][6:10], "little", signed=True) for i in MASTERS}
    out = []
    for _ in range(n):
        t = time.perf_counter()
        bus.sync_read(MASTERS, A_PRESENT, PRESENT_LEN)
        bus.sync_write(A_GOAL_POS, 4, goals)
        out.append((time.perf_counter() - t) * 1000)
    assert bus.stats.timeouts == 0, bus.stats
    bus.close()
    return out


def driver_ticks(port: str, n: int) -> list[float]:
    arm = WidowXArm(BusConfig(port=port, latency_timer_ms=100.0), ArmConfig(profile_velocity=0))
    arm.connect()
    q = arm.read_state().vector
    out = []
    for k in range(n):
        t = time.perf_counter()
        arm.read_state()
        arm.command(q + np.array([0.05 * np.sin(k / 20), 0, 0, 0, 0, 0, 0]))
        out.append((time.perf_counter() - t) * 1000)
    arm.disconnect()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--cycles", type=int, default=500)
    n = ap.parse_args().cycles
    floor, nbytes = wire_floor_ms()
    ffloor, fbytes = wire_floor_ms(fast=True)
    print(f"wire-time floor at 1 Mbps: sync read + sync write of 7 masters = {nbytes} B -> {floor:.3f} ms "
          f"(fast sync read: {fbytes} B -> {ffloor:.3f} ms)")
    print(f"cycles per configuration: {n}; 10 Hz budget is 100 ms; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores\n")
    with DxlEmulator(build_chain(WX250S)) as emu:
        rows = [("bus cycle, emulator in a thread", bus_cycles(emu.port, n), floor),
                ("bus cycle, fast sync read, thread", bus_cycles(emu.port, n, fast=True), ffloor),
                ("driver tick (read_state+command), thread", driver_ticks(emu.port, n), floor)]
    proc = subprocess.Popen([sys.executable, "-m", "hime.robots.dxl_emulator"], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        time.sleep(0.3)
        rows.append(("bus cycle, emulator in its own process", bus_cycles(path, n), floor))
    finally:
        proc.terminate()
        proc.wait()
    with DxlEmulator(build_chain(WX250S), wire_time=True) as emu:
        rows.append(("bus cycle, emulator holding wire time", bus_cycles(emu.port, n), floor))
    for name, samples, fl in rows:
        print(f"{name:44s} {stats(samples)}   median/floor {statistics.median(samples) / fl:5.2f}x")


if __name__ == "__main__":
    main()
