"""A Dynamixel Protocol 2.0 servo chain on a pty, for the real dynamixel-sdk to talk to.

No arm is attached to CI, yet the driver's code path (framing, CRC, byte stuffing, sync reads in
parameter order, shadow servos, hardware-error bits, timeouts) is exactly what breaks on a real
bus. So the project emulates the *bus*, not the SDK: `PortHandler('/dev/pts/N')` opens the pty
slave unchanged, and every byte goes through the same code a U2D2 would see.

The model per servo is its control table (XM430-W350 or XL430-W250 layout) plus a simple motion
law: with torque on, Present Position moves toward Goal Position at the Profile Velocity (or the
Velocity Limit when that is 0); in PWM mode it moves at a speed proportional to Goal PWM until a
mechanical stop. Faults can be injected per servo (silent, corrupt replies, hardware-error bit,
overheating, low voltage) to exercise the driver's safe paths.

Time is a callable: wall time by default; `ManualClock` lets the sim-dxl robot advance the motion
exactly one control period per step, so a simulated episode does not depend on machine load.

`python -m hime.robots.dxl_emulator --model wx250s` prints the device path on its first line and
serves until interrupted.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import select
import sys
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Literal

from hime.robots.wx250s import MODEL_NUMBERS, TABLES, ArmTable, rad_to_pulse

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------------
# framing: CRC-16 (poly 0x8005, CRC-16/BUYPASS) and byte stuffing

HEADER = b"\xff\xff\xfd\x00"
BROADCAST_ID = 0xFE
INST_STATUS = 0x55


def _crc_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return table


_CRC_TABLE = _crc_table()


def crc16(data: bytes | bytearray, crc: int = 0) -> int:
    for b in data:
        crc = ((crc << 8) ^ _CRC_TABLE[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def stuff(payload: bytes) -> bytes:
    """Insert an extra FD after every FF FF FD inside INST..params (not header, not CRC)."""
    return payload.replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")


def unstuff(payload: bytes) -> bytes:
    return payload.replace(b"\xff\xff\xfd\xfd", b"\xff\xff\xfd")


def packet(dxl_id: int, body: bytes, *, stuffing: bool = True) -> bytes:
    """A whole packet: header, ID, LEN, body (INST + params, stuffed), CRC little-endian."""
    body = stuff(body) if stuffing else body
    head = HEADER + bytes([dxl_id]) + (len(body) + 2).to_bytes(2, "little")
    crc = crc16(head + body)
    return head + body + crc.to_bytes(2, "little")


def instruction_packet(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    return packet(dxl_id, bytes([inst]) + params)


def status_packet(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    return packet(dxl_id, bytes([INST_STATUS, error]) + params)


# --------------------------------------------------------------------------------------------
# control tables


@dataclass(frozen=True)
class Item:
    addr: int
    size: int
    name: str
    writable: bool
    default_xm: int = 0
    default_xl: int | None = None
    signed: bool = False
    xm_only: bool = False

    @property
    def eeprom(self) -> bool:
        return self.addr < 64


_ITEMS: tuple[Item, ...] = (
    Item(0, 2, "model_number", False, 1020, 1060),
    Item(2, 4, "model_information", False),
    Item(6, 1, "firmware_version", False, 46),
    Item(7, 1, "id", True, 1),
    Item(8, 1, "baud_rate", True, 1),
    Item(9, 1, "return_delay_time", True, 250),
    Item(10, 1, "drive_mode", True),
    Item(11, 1, "operating_mode", True, 3),
    Item(12, 1, "secondary_id", True, 255),
    Item(13, 1, "protocol_type", True, 2),
    Item(20, 4, "homing_offset", True, signed=True),
    Item(24, 4, "moving_threshold", True, 10),
    Item(31, 1, "temperature_limit", True, 80, 72),
    Item(32, 2, "max_voltage_limit", True, 160, 140),
    Item(34, 2, "min_voltage_limit", True, 95, 60),
    Item(36, 2, "pwm_limit", True, 885),
    Item(38, 2, "current_limit", True, 1193, xm_only=True),
    Item(44, 4, "velocity_limit", True, 350, 265),
    Item(48, 4, "max_position_limit", True, 4095),
    Item(52, 4, "min_position_limit", True, 0),
    Item(63, 1, "shutdown", True, 52),
    Item(64, 1, "torque_enable", True),
    Item(65, 1, "led", True),
    Item(68, 1, "status_return_level", True, 2),
    Item(69, 1, "registered_instruction", False),
    Item(70, 1, "hardware_error_status", False),
    Item(76, 2, "velocity_i_gain", True, 1920, 1000),
    Item(78, 2, "velocity_p_gain", True, 100),
    Item(80, 2, "position_d_gain", True, 0, 4000),
    Item(82, 2, "position_i_gain", True),
    Item(84, 2, "position_p_gain", True, 800, 640),
    Item(88, 2, "feedforward_2nd_gain", True),
    Item(90, 2, "feedforward_1st_gain", True),
    Item(98, 1, "bus_watchdog", True),
    Item(100, 2, "goal_pwm", True, 885, signed=True),
    Item(102, 2, "goal_current", True, 1193, signed=True, xm_only=True),
    Item(104, 4, "goal_velocity", True, signed=True),
    Item(108, 4, "profile_acceleration", True),
    Item(112, 4, "profile_velocity", True),
    Item(116, 4, "goal_position", True, 2048, signed=True),
    Item(120, 2, "realtime_tick", False),
    Item(122, 1, "moving", False),
    Item(123, 1, "moving_status", False),
    Item(124, 2, "present_pwm", False, signed=True),
    Item(126, 2, "present_current", False, signed=True),
    Item(128, 4, "present_velocity", False, signed=True),
    Item(132, 4, "present_position", False, signed=True),
    Item(136, 4, "velocity_trajectory", False, signed=True),
    Item(140, 4, "position_trajectory", False, signed=True),
    Item(144, 2, "present_input_voltage", False, 120),
    Item(146, 1, "present_temperature", False, 30),
)
TABLE_SIZE = 700
OPERATING_MODES = {"XM430-W350": {0, 1, 3, 4, 5, 16}, "XL430-W250": {1, 3, 4, 16}}
BAUD_CODES = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}
RPM_UNIT = 0.229  # rev/min per velocity unit
ERR_RESULT, ERR_INSTRUCTION, ERR_CRC, ERR_RANGE, ERR_LENGTH, ERR_LIMIT, ERR_ACCESS = 1, 2, 3, 4, 5, 6, 7
HW_VOLTAGE, HW_OVERHEAT, HW_ENCODER, HW_SHOCK, HW_OVERLOAD = 0x01, 0x04, 0x08, 0x10, 0x20

Fault = Literal["silent", "corrupt", "hw_error", "overheat", "low_voltage"]
FAULTS: tuple[str, ...] = ("silent", "corrupt", "hw_error", "overheat", "low_voltage")


def items_for(model: str) -> dict[str, Item]:
    return {it.name: it for it in _ITEMS if not (it.xm_only and model != "XM430-W350")}


class ManualClock:
    """A clock that moves only when told (`advance(dt)`), until `free_run()` hands it to wall time.

    The sim-dxl robot advances it one control period per step; its safe path, which waits for
    the servos in wall time like on a real arm, switches it to free running.
    """

    def __init__(self, t0: float = 0.0) -> None:
        self.t = t0
        self._free_since: float | None = None

    def __call__(self) -> float:
        if self._free_since is not None:
            return self.t + time.monotonic() - self._free_since
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt

    def free_run(self) -> None:
        if self._free_since is None:
            self._free_since = time.monotonic()


@dataclass
class Servo:
    """One emulated servo: its control table bytes, its shaft, and its injected faults."""

    dxl_id: int
    model: str
    clock: Callable[[], float]
    raw: float = 2048.0
    """Shaft position in pulses without Homing Offset (Present Position = raw + offset)."""
    hard_stops: tuple[float, float] | None = None
    temperature: int = 30
    """°C; the "overheat" fault overrides it with Temperature Limit + 3."""
    voltage: int = 120
    """Input voltage in 0.1 V; the "low_voltage" fault overrides it with Min Voltage Limit - 5."""
    faults: set[str] = field(default_factory=set)
    table: bytearray = field(default_factory=lambda: bytearray(TABLE_SIZE))
    items: dict[str, Item] = field(init=False)
    _t: float = field(init=False)
    _velocity: float = field(init=False, default=0.0)
    _registered: tuple[int, bytes] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        self.items = items_for(self.model)
        self.factory_defaults()
        self._t = self.clock()

    # ---- table access
    def factory_defaults(self) -> None:
        """RAM and EEPROM defaults; the ID is kept (as a factory reset with option 0x01 would)."""
        for it in self.items.values():
            default = it.default_xl if (self.model != "XM430-W350" and it.default_xl is not None) else it.default_xm
            self._put(it, default)
        self._put(self.items["model_number"], MODEL_NUMBERS[self.model])
        self._put(self.items["id"], self.dxl_id)
        self.set("goal_position", round(self.present()))

    def reset_ram(self) -> None:
        """REBOOT: RAM back to defaults, EEPROM kept, hardware error cleared."""
        keep = {n: self.get(n) for n, it in self.items.items() if it.eeprom}
        self.factory_defaults()
        for n, v in keep.items():
            self.set(n, v)
        self.set("goal_position", round(self.present()))
        self.set("goal_pwm", self.get("pwm_limit"))

    def _put(self, it: Item, value: int) -> None:
        self.table[it.addr : it.addr + it.size] = int(value).to_bytes(it.size, "little", signed=it.signed and value < 0)

    def get(self, name: str) -> int:
        it = self.items[name]
        return int.from_bytes(self.table[it.addr : it.addr + it.size], "little", signed=it.signed)

    def set(self, name: str, value: int) -> None:
        self._put(self.items[name], int(value))

    # ---- motion
    def present(self) -> float:
        return self.raw + self.get("homing_offset")

    def _max_speed(self) -> float:
        """Pulses per second the profile allows (velocity-based or time-based profile)."""
        units = self.get("profile_velocity") or self.get("velocity_limit")
        if self.get("drive_mode") & 0x04 and self.get("profile_velocity"):
            # time-based profile: Profile Velocity is the move's duration in ms
            dist = abs(self.get("goal_position") - self.present())
            return max(dist / (self.get("profile_velocity") / 1000.0), 1.0)
        return units * RPM_UNIT / 60.0 * 4096.0

    def advance(self) -> None:
        """Move the shaft for the time elapsed since the last call, then refresh Present items."""
        now = self.clock()
        dt, self._t = max(now - self._t, 0.0), now
        self._check_health()
        velocity = 0.0
        if self.get("torque_enable") and dt > 0:
            mode = self.get("operating_mode")
            before = self.raw
            if mode == 16:
                frac = self.get("goal_pwm") / max(self.get("pwm_limit"), 1)
                self.raw += frac * self.get("velocity_limit") * RPM_UNIT / 60.0 * 4096.0 * dt
            elif mode in (3, 4, 5):
                err = self.get("goal_position") - self.present()
                step = min(abs(err), self._max_speed() * dt)
                self.raw += step if err > 0 else -step
            if self.hard_stops is not None:
                self.raw = min(max(self.raw, self.hard_stops[0]), self.hard_stops[1])
            velocity = (self.raw - before) / dt
        self._velocity = velocity if dt > 0 else self._velocity
        pos = self.present()
        self.set("present_position", round(pos))
        self.set("present_velocity", round(self._velocity / 4096.0 * 60.0 / RPM_UNIT))
        pushing = self.get("torque_enable") and self.get("operating_mode") == 16 and abs(self._velocity) < 1e-6
        load = round(1000 * self.get("goal_pwm") / max(self.get("pwm_limit"), 1)) if pushing else 0
        self.set("present_current", load)
        self.set("moving", int(abs(self._velocity) > self.get("moving_threshold") * RPM_UNIT / 60 * 4096))
        self.set("realtime_tick", int(now * 1000) % 32768)

    def _check_health(self) -> None:
        """Injected environment faults become Hardware Error bits; Shutdown ones drop torque."""
        temp = self.get("temperature_limit") + 3 if "overheat" in self.faults else self.temperature
        volts = self.get("min_voltage_limit") - 5 if "low_voltage" in self.faults else self.voltage
        self.set("present_temperature", max(temp, 0))
        self.set("present_input_voltage", max(volts, 0))
        bits = self.get("hardware_error_status")
        if temp > self.get("temperature_limit"):
            bits |= HW_OVERHEAT
        if not self.get("min_voltage_limit") <= volts <= self.get("max_voltage_limit"):
            bits |= HW_VOLTAGE
        if "hw_error" in self.faults:
            bits |= HW_OVERLOAD
        self.set("hardware_error_status", bits)
        if bits & self.get("shutdown"):
            self.set("torque_enable", 0)

    def alert(self) -> int:
        return 0x80 if self.get("hardware_error_status") else 0

    # ---- instructions
    def read(self, addr: int, length: int) -> tuple[int, bytes]:
        if addr < 0 or length < 0 or addr + length > TABLE_SIZE:
            return ERR_ACCESS, b""
        self.advance()
        return 0, bytes(self.table[addr : addr + length])

    def write(self, addr: int, data: bytes, *, via_secondary: bool = False, check_only: bool = False) -> int:
        """Apply a write covering whole items; returns a Protocol 2.0 error number (0 = ok)."""
        self.advance()
        end = addr + len(data)
        touched = [it for it in self.items.values() if it.addr < end and addr < it.addr + it.size]
        if not touched:
            return ERR_ACCESS
        for it in touched:
            if it.addr < addr or it.addr + it.size > end:
                return ERR_LENGTH
            if not it.writable or (it.eeprom and (self.get("torque_enable") or via_secondary)):
                return ERR_ACCESS
        values = {it.name: int.from_bytes(data[it.addr - addr : it.addr - addr + it.size], "little", signed=it.signed)
                  for it in touched}
        err = self._validate(values)
        if err or check_only:
            return err
        for name, value in values.items():
            self.set(name, value)
        if "operating_mode" in values:
            self.set("profile_velocity", 0)
            self.set("profile_acceleration", 0)
            self.set("goal_pwm", self.get("pwm_limit"))
        if values.get("torque_enable") and self.get("hardware_error_status") & self.get("shutdown"):
            self.set("torque_enable", 0)
            return ERR_RESULT
        if values.get("torque_enable"):
            self._t = self.clock()
        return 0

    def _validate(self, values: dict[str, int]) -> int:
        if "operating_mode" in values and values["operating_mode"] not in OPERATING_MODES[self.model]:
            return ERR_RANGE
        if "torque_enable" in values and values["torque_enable"] not in (0, 1):
            return ERR_RANGE
        if "goal_position" in values and self.get("operating_mode") == 3:
            lo, hi = self.get("min_position_limit"), self.get("max_position_limit")
            if not lo <= values["goal_position"] <= hi:
                return ERR_LIMIT
        if "goal_pwm" in values and abs(values["goal_pwm"]) > self.get("pwm_limit"):
            return ERR_LIMIT
        return 0

    def replies(self) -> bool:
        return "silent" not in self.faults


# --------------------------------------------------------------------------------------------
# the chain: instruction dispatch


class ServoChain:
    """Servos sharing one bus. Dispatches decoded instructions and returns the reply packets."""

    def __init__(self, servos: Iterable[Servo]) -> None:
        self.servos: dict[int, Servo] = {s.dxl_id: s for s in servos}
        self.lock = threading.RLock()
        self.baudrate = 1_000_000

    def _hears(self, s: Servo) -> bool:
        return s.replies() and BAUD_CODES.get(s.get("baud_rate")) == self.baudrate

    def primary(self, dxl_id: int) -> Servo | None:
        s = self.servos.get(dxl_id)
        return s if s is not None and self._hears(s) else None

    def targets(self, dxl_id: int) -> list[tuple[Servo, bool]]:
        """Servos executing a write to `dxl_id`: its primary, then shadows listening on it."""
        out = []
        if (p := self.primary(dxl_id)) is not None:
            out.append((p, False))
        for s in self.servos.values():
            if s.dxl_id != dxl_id and self._hears(s) and s.get("secondary_id") == dxl_id and dxl_id < 253:
                out.append((s, True))
        return out

    def status(self, s: Servo, err: int, params: bytes = b"") -> bytes:
        pkt = status_packet(s.dxl_id, err | s.alert(), params)
        if "corrupt" in s.faults:
            pkt = pkt[:-1] + bytes([pkt[-1] ^ 0x5A])
        return pkt

    def _write_all(self, dxl_id: int, addr: int, data: bytes) -> int:
        err = 0
        for s, secondary in self.targets(dxl_id):
            e = s.write(addr, data, via_secondary=secondary)
            if not secondary:
                err = e
        return err

    def _reply_write(self, dxl_id: int, err: int) -> list[bytes]:
        p = self.primary(dxl_id)
        if p is None or dxl_id == BROADCAST_ID or p.get("status_return_level") < 2:
            return []
        return [self.status(p, err)]

    def dispatch(self, dxl_id: int, inst: int, params: bytes) -> list[bytes]:
        with self.lock:
            return self._dispatch(dxl_id, inst, params)

    def _dispatch(self, dxl_id: int, inst: int, p: bytes) -> list[bytes]:  # one table of cases
        u16 = lambda i: int.from_bytes(p[i : i + 2], "little")  # noqa: E731
        if inst == 0x01:  # PING
            ids = sorted(self.servos) if dxl_id == BROADCAST_ID else [dxl_id]
            out = []
            for i in ids:
                if (s := self.primary(i)) is not None:
                    s.advance()
                    out.append(self.status(s, 0, s.get("model_number").to_bytes(2, "little")
                                           + bytes([s.get("firmware_version")])))
            return out
        if inst == 0x02:  # READ
            s = self.primary(dxl_id)
            if s is None or len(p) != 4 or s.get("status_return_level") < 1:
                return []
            err, data = s.read(u16(0), u16(2))
            return [self.status(s, err, data)]
        if inst in (0x03, 0x04):  # WRITE, REG_WRITE
            if len(p) < 3:
                return self._reply_write(dxl_id, ERR_LENGTH)
            if inst == 0x04:
                err = 0
                for s, secondary in self.targets(dxl_id):
                    e = s.write(u16(0), p[2:], via_secondary=secondary, check_only=True)
                    if not e:
                        s._registered = (u16(0), p[2:])
                        s.set("registered_instruction", 1)
                    err = err if secondary else e
                return self._reply_write(dxl_id, err)
            return self._reply_write(dxl_id, self._write_all(dxl_id, u16(0), p[2:]))
        if inst == 0x05:  # ACTION
            for s, _ in self.targets(dxl_id) if dxl_id != BROADCAST_ID else [(s, False) for s in self.servos.values()]:
                if s._registered is not None:
                    s.write(*s._registered)
                    s._registered = None
                    s.set("registered_instruction", 0)
            return self._reply_write(dxl_id, 0)
        if inst == 0x08:  # REBOOT
            s = self.primary(dxl_id)
            if s is None:
                return []
            s.reset_ram()
            s.faults.discard("hw_error")
            return [self.status(s, 0)]
        if inst in (0x82, 0x8A):  # SYNC_READ, FAST_SYNC_READ
            addr, length = u16(0), u16(2)
            reads = [(i, addr, length) for i in p[4:]]
            return self._group_read(reads, fast=inst == 0x8A)
        if inst in (0x92, 0x9A):  # BULK_READ, FAST_BULK_READ
            reads = [(p[i], u16(i + 1), u16(i + 3)) for i in range(0, len(p) - 4, 5)]
            return self._group_read(reads, fast=inst == 0x9A)
        if inst == 0x83:  # SYNC_WRITE
            addr, length = u16(0), u16(2)
            for i in range(4, len(p) - length, length + 1):
                self._write_all(p[i], addr, p[i + 1 : i + 1 + length])
            return []
        if inst == 0x93:  # BULK_WRITE
            i = 0
            while i + 5 <= len(p):
                n = u16(i + 3)
                self._write_all(p[i], u16(i + 1), p[i + 5 : i + 5 + n])
                i += 5 + n
            return []
        s = self.primary(dxl_id)
        return [] if s is None or dxl_id == BROADCAST_ID else [self.status(s, ERR_INSTRUCTION)]

    def _group_read(self, reads: list[tuple[int, int, int]], *, fast: bool) -> list[bytes]:
        """Each servo answers in parameter order; a fast read packs all answers in one packet."""
        answers = []
        for dxl_id, addr, length in reads:
            s = self.primary(dxl_id)
            if s is None or s.get("status_return_level") < 1:
                if fast:
                    break  # the chain of a fast reply is broken at the first silent servo
                continue
            err, data = s.read(addr, length)
            answers.append((s, err | s.alert(), data))
        if not fast:
            return [self.status(s, err, data) for s, err, data in answers]
        if not answers:
            return []
        body_len = 1 + sum(len(d) + 4 for _, _, d in answers)
        buf = bytearray(HEADER + bytes([BROADCAST_ID]) + body_len.to_bytes(2, "little") + bytes([INST_STATUS]))
        for k, (s, err, data) in enumerate(answers):
            buf += bytes([err, s.dxl_id]) + data
            crc = crc16(buf)
            if k == len(answers) - 1 and any("corrupt" in a[0].faults for a in answers):
                crc ^= 0x5A5A
            buf += crc.to_bytes(2, "little")
        return [bytes(buf)]


# --------------------------------------------------------------------------------------------
# the pty server


def _pty_baud(fd: int) -> int | None:
    speed = termios.tcgetattr(fd)[5]
    for rate in BAUD_CODES.values():
        if getattr(termios, f"B{rate}", None) == speed:
            return rate
    return None


class DxlEmulator:
    """A servo chain served on a pty by a background thread. Use as a context manager.

    `wire_time=True` holds each reply for the bytes' time at the port's baud rate (10 bits a
    byte), so cycle timings resemble a real 1 Mbps bus; `reply_delay_s` adds a fixed latency.
    """

    def __init__(self, chain: ServoChain, *, wire_time: bool = False, reply_delay_s: float = 0.0) -> None:
        self.chain = chain
        self.wire_time = wire_time
        self.reply_delay_s = reply_delay_s
        self.packets_in = 0
        self.corrupt_in = 0
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.port: str = ""

    # ---- lifecycle
    def start(self) -> DxlEmulator:
        master, slave = os.openpty()
        tty.setraw(slave)
        tty.setraw(master)
        self._master, self._slave = master, slave
        self.port = os.ttyname(slave)
        self._stop.clear()
        self._thread = threading.Thread(target=self._serve, name="dxl-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the pty; the host's next call then fails with an I/O error."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def __enter__(self) -> DxlEmulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- faults and inspection
    def inject(self, fault: Fault, dxl_id: int) -> None:
        if fault not in FAULTS:
            raise ValueError(f"unknown fault {fault!r}; one of {FAULTS}")
        with self.chain.lock:
            self.chain.servos[dxl_id].faults.add(fault)

    def clear_faults(self, dxl_id: int | None = None) -> None:
        with self.chain.lock:
            for s in self.chain.servos.values():
                if dxl_id is None or s.dxl_id == dxl_id:
                    s.faults.clear()

    def wait_packets(self, count: int, timeout_s: float = 1.0) -> bool:
        """Wait until `count` packets have been executed: a write has no reply to wait for."""
        deadline = time.monotonic() + timeout_s
        while self.packets_in < count:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.0002)
        return True

    def servo(self, dxl_id: int) -> Servo:
        return self.chain.servos[dxl_id]

    def value(self, dxl_id: int, name: str) -> int:
        with self.chain.lock:
            s = self.chain.servos[dxl_id]
            s.advance()
            return s.get(name)

    # ---- serving
    def _serve(self) -> None:
        buf = bytearray()
        master = self._master
        assert master is not None
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([master], [], [], 0.05)
                if not ready:
                    continue
                buf += os.read(master, 4096)
            except OSError:
                return
            for reply in self._consume(buf):
                if self.reply_delay_s:
                    time.sleep(self.reply_delay_s)
                try:
                    os.write(master, reply)
                except OSError:
                    return

    def _consume(self, buf: bytearray) -> list[bytes]:
        """Take every complete packet out of `buf` (resyncing on garbage) and dispatch it."""
        out: list[bytes] = []
        while True:
            start = buf.find(HEADER)
            if start < 0:
                del buf[: max(len(buf) - 3, 0)]
                return out
            del buf[:start]
            if len(buf) < 7:
                return out
            length = int.from_bytes(buf[5:7], "little")
            if length < 3 or length > 1024:
                del buf[0]
                continue
            if len(buf) < 7 + length:
                return out
            pkt = bytes(buf[: 7 + length])
            if crc16(pkt[:-2]) != int.from_bytes(pkt[-2:], "little"):
                self.corrupt_in += 1
                del buf[0]  # no reply to a corrupted packet; resync on the next header
                continue
            del buf[: 7 + length]
            self._sync_baud()
            body = unstuff(pkt[7:-2])
            replies = self.chain.dispatch(pkt[4], body[0], body[1:])
            self.packets_in += 1
            if self.wire_time:
                nbytes = len(pkt) + sum(len(r) for r in replies)
                time.sleep(nbytes * 10 / self.chain.baudrate)
            out.extend(replies)

    def _sync_baud(self) -> None:
        """A pty stores the speed the host set: a servo at another baud rate hears only noise."""
        if self._master is not None:
            rate = _pty_baud(self._master)
            if rate is not None:
                self.chain.baudrate = rate


# --------------------------------------------------------------------------------------------
# the wx250s chain


def build_chain(table: ArmTable, *, clock: Callable[[], float] = time.monotonic, configured: bool = True,
                pose: Literal["sleep", "home"] | Sequence[float] = "sleep", gripper: float = 0.5,
                shadow_error: int = 6) -> ServoChain:
    """Servos laid out as `table`. `configured=True`: EEPROM as Interbotix ships the arm.

    The arm starts at `pose` (its sleep pose by default, or 6 joint angles), the gripper at
    opening `gripper`; each shadow's shaft reads `shadow_error` pulses off its master (real horns
    are never aligned exactly), which the driver's calibration removes.
    """
    q6 = table.sleep if pose == "sleep" else table.home if pose == "home" else tuple(pose)  # type: ignore[arg-type]
    geom = table.gripper_geometry
    q = dict(zip(table.joint_names, (*q6, geom.opening_to_theta(gripper)), strict=True))
    stops = (rad_to_pulse(geom.opening_to_theta(0.0)), rad_to_pulse(geom.opening_to_theta(1.0)))
    servos = []
    for m in table.motors:
        master = table.by_id(m.shadow_of) if m.shadow_of is not None else m
        raw = float(rad_to_pulse(q[master.name]))
        if m.shadow_of is not None:
            raw += shadow_error
        s = Servo(m.id, m.model, clock, raw=raw,
                  hard_stops=(float(stops[0]), float(stops[1])) if m.name == table.gripper else None)
        s.set("baud_rate", 3)  # the Interbotix chain runs at 1 Mbps from the factory
        if configured:
            s.set("return_delay_time", table.return_delay_time)
            s.set("velocity_limit", table.velocity_limit)
            s.set("drive_mode", m.drive_mode)
            s.set("secondary_id", m.secondary_id)
            s.set("min_position_limit", m.min_pulse)
            s.set("max_position_limit", m.max_pulse)
        s.advance()
        s.set("goal_position", s.get("present_position"))
        servos.append(s)
    return ServoChain(servos)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hime.robots.dxl_emulator",
                                 description="Serve an emulated Dynamixel chain on a pty until interrupted.")
    ap.add_argument("--model", default="wx250s", choices=sorted(TABLES))
    ap.add_argument("--wire-time", action="store_true", help="hold replies for their 1 Mbps wire time")
    ap.add_argument("--reply-delay-ms", type=float, default=0.0)
    ap.add_argument("--factory", action="store_true", help="factory EEPROM instead of the Interbotix settings")
    ap.add_argument("--pose", choices=("sleep", "home"), default="sleep")
    args = ap.parse_args(argv)
    chain = build_chain(TABLES[args.model], configured=not args.factory, pose=args.pose)
    emu = DxlEmulator(chain, wire_time=args.wire_time, reply_delay_s=args.reply_delay_ms / 1000)
    try:
        emu.start()
        print(emu.port, flush=True)
        print(f"{args.model}: IDs {sorted(chain.servos)} at 1 Mbps; Ctrl-C to stop", file=sys.stderr, flush=True)
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
