"""The Protocol 2.0 emulator, spoken to by the real dynamixel-sdk over a pty."""

from __future__ import annotations

import signal
import time

import dynamixel_sdk as sdk
import pytest
import serial

from hime.robots.dxl_emulator import (
    DxlEmulator,
    ManualClock,
    ServoChain,
    build_chain,
    crc16,
    instruction_packet,
    status_packet,
    stuff,
    unstuff,
)
from hime.robots.wx250s import WX250S, rad_to_pulse
from robot_helpers import emulator_fixture, sdk_port, spawn, wait_ping  # noqa: F401 - fixtures by name

IDS = [1, 2, 4, 6, 7, 8, 9]


def test_crc_and_packets_match_the_emanual_vectors() -> None:
    assert crc16(b"123456789") == 0xFEE8
    assert instruction_packet(1, 0x01).hex(" ") == "ff ff fd 00 01 03 00 01 19 4e"
    assert status_packet(1, 0, bytes([0x06, 0x04, 0x26])).hex(" ").endswith("65 5d")
    sync_write = instruction_packet(0xFE, 0x83, bytes.fromhex("7400 0400 01 96000000 02 aa000000"))
    assert sync_write[-2:].hex(" ") == "82 87"


def test_byte_stuffing_round_trip() -> None:
    body = bytes.fromhex("03 7400 fffffd 00")
    assert stuff(body) == bytes.fromhex("03 7400 fffffdfd 00")
    assert unstuff(stuff(body)) == body


def test_ping_models_and_an_absent_id(emulator: DxlEmulator) -> None:
    port, ph = sdk_port(emulator.port)
    models = {i: ph.ping(port, i)[0] for i in range(1, 10)}
    assert models == {i: (1060 if i in (8, 9) else 1020) for i in range(1, 10)}
    assert ph.ping(port, 42)[1] == sdk.COMM_RX_TIMEOUT
    found, comm = ph.broadcastPing(port)
    assert comm == sdk.COMM_SUCCESS and sorted(found) == list(range(1, 10))
    port.closePort()


def test_shadows_follow_writes_and_never_answer_on_the_secondary_id(emulator: DxlEmulator) -> None:
    port, ph = sdk_port(emulator.port)
    assert ph.write1ByteTxRx(port, 2, 64, 1) == (sdk.COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 3, 64)[0] == 1  # shadow 3 took the torque write sent to 2
    w = sdk.GroupSyncWrite(port, ph, 116, 4)
    w.addParam(2, list((2100).to_bytes(4, "little")))
    assert w.txPacket() == sdk.COMM_SUCCESS
    assert ph.read4ByteTxRx(port, 3, 116)[0] == 2100
    replies = emulator.chain.dispatch(2, 0x02, bytes.fromhex("8400 0400"))
    assert len(replies) == 1 and replies[0][4] == 2  # only the master answers a read of ID 2
    # EEPROM cannot be written through a secondary ID, nor while torque is on
    assert ph.write1ByteTxRx(port, 2, 9, 5)[1] == 7
    port.closePort()


def test_sync_fast_and_bulk_reads(emulator: DxlEmulator) -> None:
    port, ph = sdk_port(emulator.port)
    expected = {i: emulator.value(i, "present_position") for i in IDS}
    g = sdk.GroupSyncRead(port, ph, 126, 12)
    for i in IDS:
        g.addParam(i)
    assert g.txRxPacket() == sdk.COMM_SUCCESS
    assert {i: g.getData(i, 132, 4) for i in IDS} == expected
    assert g.fastSyncRead() == sdk.COMM_SUCCESS
    assert {i: g.getData(i, 132, 4) for i in IDS} == expected
    b = sdk.GroupBulkRead(port, ph)
    b.addParam(1, 132, 4)
    b.addParam(9, 0, 2)
    assert b.txRxPacket() == sdk.COMM_SUCCESS
    assert (b.getData(1, 132, 4), b.getData(9, 0, 2)) == (expected[1], 1060)
    assert b.fastBulkRead() == sdk.COMM_SUCCESS
    assert (b.getData(1, 132, 4), b.getData(9, 0, 2)) == (expected[1], 1060)
    port.closePort()


def test_a_corrupted_packet_gets_no_reply_and_does_not_swallow_the_next(emulator: DxlEmulator) -> None:
    ser = serial.Serial(emulator.port, 1_000_000, timeout=0.3)
    bad = bytearray(instruction_packet(1, 0x01))
    bad[-1] ^= 0xFF
    ser.write(bytes(bad) + instruction_packet(2, 0x01))
    reply = ser.read(14)
    ser.close()
    assert reply[4] == 2 and len(reply) == 14  # one ping status, from ID 2 only
    assert emulator.corrupt_in >= 1


def test_servos_move_at_the_profile_velocity_once_torque_is_on() -> None:
    clock = ManualClock()
    chain: ServoChain = build_chain(WX250S, clock=clock, pose="home")
    s = chain.servos[1]
    s.write(116, (3000).to_bytes(4, "little"))
    clock.advance(0.5)
    s.advance()
    assert s.get("present_position") == 2048  # torque off: nothing moves
    assert s.write(112, (50).to_bytes(4, "little")) == 0  # 50 x 0.229 rpm
    assert s.write(64, b"\x01") == 0
    clock.advance(0.2)
    s.advance()
    expect = 2048 + 50 * 0.229 / 60 * 4096 * 0.2
    assert abs(s.get("present_position") - expect) <= 1
    assert s.get("moving") == 1
    clock.advance(5.0)
    s.advance()
    assert s.get("present_position") == 3000
    assert s.write(116, (rad_to_pulse(4.0)).to_bytes(4, "little")) == 6  # beyond the position limit


def test_module_cli_prints_the_device_and_serves_until_interrupted() -> None:
    proc = spawn("-m", "hime.robots.dxl_emulator", "--model", "wx250s")
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/")
        port, ph = sdk_port(path)
        assert wait_ping(port, ph, 9) == 1060
        port.closePort()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("fault", ["silent", "corrupt"])
def test_injected_comm_faults_as_the_sdk_sees_them(emulator: DxlEmulator, fault: str) -> None:
    port, ph = sdk_port(emulator.port)
    emulator.inject(fault, 4)  # type: ignore[arg-type]
    t0 = time.monotonic()
    comm = ph.read4ByteTxRx(port, 4, 132)[1]
    assert comm == (sdk.COMM_RX_TIMEOUT if fault == "silent" else sdk.COMM_RX_CORRUPT)
    assert time.monotonic() - t0 < 1.0
    assert ph.read4ByteTxRx(port, 2, 132)[1] == sdk.COMM_SUCCESS
    emulator.clear_faults()
    assert ph.read4ByteTxRx(port, 4, 132)[1] == sdk.COMM_SUCCESS
    port.closePort()

