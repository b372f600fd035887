"""A Dynamixel Protocol 2.0 bus on dynamixel-sdk, owned by one thread.

The SDK blocks and busy-polls, and its `is_using` guard is not thread-safe: two threads on one
PortHandler interleave packets. So one single-worker executor owns the PortHandler, and every
transaction (or a whole sequence, via `run`) executes there; callers on any thread just wait
for the result. Code already on the port thread runs inline, so a sequence can call primitives.

Failures become `hime.errors`: a missing or garbled answer (after `retries` more tries) is a
`ServoTimeout` naming the servo; an error byte in a status packet is a `ServoFault`; an OS-level
failure of the port (unplugged U2D2, closed pty) is a `RobotError`. The Alert bit (hardware
error present) is recorded per ID in `alerts` for the arm to decode, because it arrives on reads
that otherwise succeed.
"""

from __future__ import annotations

import logging
import termios
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import dynamixel_sdk as sdk
import serial
from pydantic import BaseModel, ConfigDict, Field

from hime.errors import RobotError, ServoFault, ServoTimeout

log = logging.getLogger(__name__)
T = TypeVar("T")

_IO_ERRORS = (OSError, termios.error, serial.SerialException, IndexError)
"""What the SDK raises instead of returning a COMM code: a closed port (EIO), a short fast reply."""


class BusConfig(BaseModel):
    """Where the bus is and how patient to be with it."""

    model_config = ConfigDict(extra="forbid")

    port: str
    baudrate: int = 1_000_000
    latency_timer_ms: float = Field(16.0, gt=0)
    """The SDK's timeout is bytes*10/baud + 2*latency + 2 ms. 16 is its default; a loaded machine
    (or a pty emulator sharing 2 cores) needs more, a U2D2 at latency_timer=1 is fine with 16."""
    retries: int = Field(1, ge=0, le=5)
    fast_read: bool = False
    """Use Fast Sync Read (one reply packet); needs servo firmware >= 45."""


class _PortHandler(sdk.PortHandler):
    """The SDK's PortHandler with a configurable timeout and stale-input flushing.

    SDK 3.8's `clearPort` only flushes output, so a reply that came after its timeout stays in
    the input buffer and can be mistaken for the next one; 4.x drops it. Do what 4.x does.
    """

    def __init__(self, port_name: str, latency_ms: float) -> None:
        super().__init__(port_name)
        self.latency_ms = latency_ms

    def setPacketTimeout(self, packet_length: int) -> None:  # SDK API
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + 2.0 * self.latency_ms + 2.0

    def clearPort(self) -> None:  # SDK API
        self.ser.reset_input_buffer()


class BusStats(BaseModel):
    """Counters a run's trace and the tests read: retries that saved a transaction, and failures."""

    transactions: int = 0
    retries: int = 0
    timeouts: int = 0
    corrupt: int = 0


def to_signed(value: int, size: int) -> int:
    """The SDK returns unsigned integers; positions, velocities and currents are two's complement."""
    bits = 8 * size
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def to_bytes(value: int, size: int) -> list[int]:
    return list(int(value).to_bytes(size, "little", signed=value < 0))


class DxlBus:
    """A serial bus of Dynamixel servos, every access on one dedicated thread."""

    def __init__(self, config: BusConfig, names: dict[int, str] | None = None) -> None:
        self.config = config
        self.names = dict(names or {})
        self.stats = BusStats()
        self.alerts: dict[int, int] = {}
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="dxl-port")
        self._port_thread: threading.Thread | None = None
        self._port: _PortHandler | None = None
        self._ph = sdk.PacketHandler(2.0)
        self._closed = False
        self._culprit: int | None = None

    # ------------------------------------------------------------------ thread ownership
    def run(self, fn: Callable[..., T], *args: object) -> T:
        """Execute `fn(*args)` on the port thread and return its result (inline if already there)."""
        if threading.current_thread() is self._port_thread:
            return fn(*args)
        if self._closed:
            raise RobotError(f"bus {self.config.port} is closed")
        return self._executor.submit(self._on_port_thread, fn, *args).result()

    def _on_port_thread(self, fn: Callable[..., T], *args: object) -> T:
        self._port_thread = threading.current_thread()
        return fn(*args)

    def who(self, dxl_id: int) -> str:
        name = self.names.get(dxl_id)
        return f"servo ID {dxl_id} ({name})" if name else f"servo ID {dxl_id}"

    @property
    def is_open(self) -> bool:
        return self._port is not None

    # ------------------------------------------------------------------ port
    def open(self) -> None:
        self.run(self._open)

    def _open(self) -> None:
        if self._port is not None:
            return
        port = _PortHandler(self.config.port, self.config.latency_timer_ms)
        try:
            ok = port.openPort() and port.setBaudRate(self.config.baudrate)
        except _IO_ERRORS as exc:
            raise RobotError(f"cannot open Dynamixel port {self.config.port}: {exc}") from exc
        if not ok:
            raise RobotError(f"cannot open Dynamixel port {self.config.port} at {self.config.baudrate} baud")
        self._port = port

    def close(self) -> None:
        """Close the port and stop the thread. Idempotent; never raises."""
        if self._closed:
            return
        try:
            self.run(self._close)
        except Exception as exc:  # closing must not mask the caller's own error
            log.warning("closing %s: %s", self.config.port, exc)
        self._closed = True
        self._executor.shutdown(wait=True)

    def _close(self) -> None:
        if self._port is not None:
            try:
                self._port.closePort()
            except _IO_ERRORS as exc:
                log.warning("closing %s: %s", self.config.port, exc)
            self._port = None

    def _need_port(self) -> _PortHandler:
        if self._port is None:
            raise RobotError(f"bus {self.config.port} is not open")
        return self._port

    # ------------------------------------------------------------------ transactions
    def _transact(self, what: str, ids: Sequence[int], fn: Callable[[], tuple[T, int, int]]) -> T:
        """Run one SDK transaction with bounded retries; map COMM codes and error bytes."""
        port = self._need_port()
        self.stats.transactions += 1
        result, err, comm = None, 0, sdk.COMM_TX_FAIL
        for attempt in range(self.config.retries + 1):
            self._culprit = None
            try:
                result, comm, err = fn()
            except _IO_ERRORS as exc:
                raise RobotError(f"bus I/O failed on {self.config.port} during {what}: {exc!r}") from exc
            if comm == sdk.COMM_SUCCESS:
                if attempt:
                    self.stats.retries += attempt
                break
            if comm == sdk.COMM_RX_CORRUPT:
                self.stats.corrupt += 1
            if comm not in (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT, sdk.COMM_PORT_BUSY):
                break
            log.warning("%s on %s: %s after %.1f ms (try %d of %d)", what, port.port_name,
                        self._ph.getTxRxResult(comm), port.getTimeSinceStart(), attempt + 1, self.config.retries + 1)
        if comm != sdk.COMM_SUCCESS:
            self.stats.timeouts += 1
            who = self.who(self._culprit) if self._culprit is not None else ", ".join(self.who(i) for i in ids)
            why = "sent corrupted replies (CRC mismatch)" if comm == sdk.COMM_RX_CORRUPT else "did not answer"
            if comm in (sdk.COMM_RX_TIMEOUT, sdk.COMM_RX_CORRUPT):
                raise ServoTimeout(f"{who} {why} to {what} on {port.port_name} "
                                   f"({self.config.retries + 1} tries)")
            raise RobotError(f"{what} on {port.port_name} failed: {self._ph.getTxRxResult(comm)}")
        self._check_error(ids[0] if ids else -1, err, what)
        return result  # type: ignore[return-value]

    def _check_error(self, dxl_id: int, err: int, what: str) -> None:
        if err & 0x80:
            self.alerts[dxl_id] = err
        if err & 0x7F:
            raise ServoFault(f"{self.who(dxl_id)} refused {what}: {self._ph.getRxPacketError(err & 0x7F)}")

    # ------------------------------------------------------------------ primitives (port thread)
    def ping(self, dxl_id: int) -> int:
        """Model number of `dxl_id`."""
        return self.run(self._transact, "ping", [dxl_id], lambda: self._ph.ping(self._need_port(), dxl_id))

    def read(self, dxl_id: int, addr: int, size: int, *, signed: bool = False) -> int:
        fn = {1: self._ph.read1ByteTxRx, 2: self._ph.read2ByteTxRx, 4: self._ph.read4ByteTxRx}[size]
        value = self.run(self._transact, f"read {size} B at {addr}", [dxl_id],
                         lambda: fn(self._need_port(), dxl_id, addr))
        return to_signed(value, size) if signed else value

    def write(self, dxl_id: int, addr: int, size: int, value: int) -> None:
        fn = {1: self._ph.write1ByteTxRx, 2: self._ph.write2ByteTxRx, 4: self._ph.write4ByteTxRx}[size]
        raw = int.from_bytes(to_bytes(value, size), "little")

        def once() -> tuple[None, int, int]:
            comm, err = fn(self._need_port(), dxl_id, addr, raw)
            return None, comm, err

        self.run(self._transact, f"write {value} at {addr}", [dxl_id], once)

    def reboot(self, dxl_id: int) -> None:
        def once() -> tuple[None, int, int]:
            comm, err = self._ph.reboot(self._need_port(), dxl_id)
            return None, comm, err

        self.run(self._transact, "reboot", [dxl_id], once)

    def sync_read(self, ids: Sequence[int], addr: int, length: int) -> dict[int, bytes]:
        """One SYNC_READ (or FAST_SYNC_READ) of `length` bytes at `addr` from `ids`.

        Built on the SDK's packet layer rather than GroupSyncRead because GroupSyncRead throws
        away each reply's error byte, and the Alert bit in it is how a servo says it is hurt.
        """
        return self.run(self._sync_read, list(ids), addr, length)

    def _sync_read(self, ids: list[int], addr: int, length: int) -> dict[int, bytes]:
        port = self._need_port()
        fast = self.config.fast_read

        def once() -> tuple[dict[int, bytes], int, int]:
            comm = self._ph.syncReadTx(port, addr, length, ids, len(ids), fast)
            if comm != sdk.COMM_SUCCESS:
                return {}, comm, 0
            return self._fast_rx(port, ids, length) if fast else self._plain_rx(port, ids, length)

        return self._transact(f"sync read of {length} B at {addr}", ids, once)

    def _plain_rx(self, port: _PortHandler, ids: list[int], length: int) -> tuple[dict[int, bytes], int, int]:
        out: dict[int, bytes] = {}
        for dxl_id in ids:
            data, comm, err = self._ph.readRx(port, dxl_id, length)
            if comm != sdk.COMM_SUCCESS:
                self._culprit = dxl_id
                return out, comm, 0
            self._check_error(dxl_id, err, "sync read")
            out[dxl_id] = bytes(data)
        return out, sdk.COMM_SUCCESS, 0

    def _fast_rx(self, port: _PortHandler, ids: list[int], length: int) -> tuple[dict[int, bytes], int, int]:
        pkt, comm = self._ph.rxPacket(port, True)
        if comm != sdk.COMM_SUCCESS:
            self._culprit = ids[0] if comm == sdk.COMM_RX_TIMEOUT else None
            return {}, comm, 0
        out: dict[int, bytes] = {}
        i = 8  # first block: ERR ID DATA CRC
        for _ in ids:
            if i + 2 + length > len(pkt):
                break
            err, dxl_id = pkt[i], pkt[i + 1]
            self._check_error(dxl_id, err, "fast sync read")
            out[dxl_id] = bytes(pkt[i + 2 : i + 2 + length])
            i += length + 4
        if set(out) != set(ids):
            self._culprit = next(i for i in ids if i not in out)
            return out, sdk.COMM_RX_CORRUPT, 0
        return out, sdk.COMM_SUCCESS, 0

    def sync_write(self, addr: int, size: int, values: dict[int, int]) -> None:
        """One SYNC_WRITE of a `size`-byte item to several IDs (no reply: nothing to wait for)."""
        self.run(self._sync_write, addr, size, dict(values))

    def _sync_write(self, addr: int, size: int, values: dict[int, int]) -> None:
        port = self._need_port()
        group = sdk.GroupSyncWrite(port, self._ph, addr, size)
        for dxl_id, value in values.items():
            group.addParam(dxl_id, to_bytes(value, size))

        def once() -> tuple[None, int, int]:
            return None, group.txPacket(), 0

        self._transact(f"sync write at {addr}", list(values), once)
