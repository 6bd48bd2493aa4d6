"""Retrying Protocol 2.0 transactions over dynamixel-sdk, with an error budget and counters.

Every exchange with the motors goes through :class:`Transport`: one attempt is one
SDK call; a transient failure (no status packet = ``COMM_RX_TIMEOUT``, bad CRC or
truncated packet = ``COMM_RX_CORRUPT``) is counted and retried up to
``retries_per_tick`` times inside the same call, and every failed attempt also
enters a rolling window; past either limit the transport raises a
:class:`BusCommunicationError` that names the port, the IDs and the SDK's result
text. A vanished device (pyserial raises: USB unplugged) is raised at once.

Sync reads return the raw bytes of each motor plus its status error byte (whose
bit 7 is the ALERT flag: a latched hardware error). Fast Sync Read is parsed here
rather than by ``GroupSyncRead`` so that the error bytes are kept and a byte-stuffed
reply (the SDK does not un-stuff fast replies) is decoded correctly. The two per-tick
transactions (Fast Sync Read, Sync Write) build and parse their frames in
agents/dynamixel/frames.py, the same bytes as the SDK's at a fraction of its CPU; the tick's
Sync Writes leave in one ``write``.
"""

from __future__ import annotations

import collections
import termios
import time
from collections.abc import Callable, Sequence
from typing import TypeVar

import msgspec
import serial
from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, COMM_TX_FAIL
from dynamixel_sdk.protocol2_packet_handler import (
    INST_PING,
    INST_READ,
    PKT_ERROR,
    PKT_ID,
    PKT_INSTRUCTION,
    PKT_LENGTH_H,
    PKT_LENGTH_L,
    PKT_PARAMETER0,
)
from dynamixel_sdk.robotis_def import BROADCAST_ID

from agents.dynamixel import frames
from agents.dynamixel.config import ErrorBudget
from agents.dynamixel.errors import BusCommunicationError, ErrorBudgetExceeded, MotorStatusError
from agents.dynamixel.packet_handler import FastPacketHandler
from agents.dynamixel.port import is_pty, present_serial_devices
from agents.dynamixel.table import STATUS_ALERT_BIT, StatusError

T = TypeVar("T")
_TRANSIENT = (COMM_RX_TIMEOUT, COMM_RX_CORRUPT)
_PKT_ID, _PKT_LEN_L, _PKT_LEN_H, _PKT_PARAM0 = 4, 5, 6, 8
_SETTLE_S = 0.002
_PING_STATUS_LENGTH = 7  # instruction, error, model number (2), firmware, CRC (2)


class BusStats(msgspec.Struct, frozen=True):
    """Snapshot of a bus's counters, for status pages and logs."""

    port: str
    transactions: int
    retries: int
    timeouts: int
    corrupt: int
    other_errors: int
    errors_in_window: int
    failures: int
    """Transactions that failed past their retries (each raised an error)."""
    last_error: str


class _Attempt(Exception):
    """One failed attempt: SDK result code, its text, the IDs involved."""

    def __init__(self, result: int, text: str, ids: Sequence[int]) -> None:
        super().__init__(text)
        self.result = result
        self.text = text
        self.ids = list(ids)


class Transport:
    """Retrying transactions on one open port (owned by the caller)."""

    def __init__(self, port_handler, port_path: str, budget: ErrorBudget) -> None:
        self.port = port_handler
        self.port_path = port_path
        self.emulated = is_pty(port_path)
        """The port is a pty (an emulated bus, ``igbt emulate``), known while it is open: the errors'
        hints fit it (a pty that vanished no longer says what it was)."""
        self.budget = budget
        self.ph = FastPacketHandler()  # the SDK's, with cheap CRC and stuffing loops
        self._window: collections.deque[int] = collections.deque()
        self.transactions = 0
        self.retries = 0
        self.timeouts = 0
        self.corrupt = 0
        self.other_errors = 0
        self.failures = 0
        self.last_error = ""
        self._requests: dict[tuple[tuple[int, ...], int, int], bytes] = {}
        """Fast Sync Read request packets, built once per (IDs, address, length)."""
        self.settle_s = _SETTLE_S
        """How long a failed attempt waits for a late answer before the retry (longer while a slow
        bus is being contacted: see DynamixelBus.patient)."""

    # -- bookkeeping -----------------------------------------------------------
    def stats(self) -> BusStats:
        self._trim_window(time.monotonic_ns())
        return BusStats(
            port=self.port_path,
            transactions=self.transactions,
            retries=self.retries,
            timeouts=self.timeouts,
            corrupt=self.corrupt,
            other_errors=self.other_errors,
            errors_in_window=len(self._window),
            failures=self.failures,
            last_error=self.last_error,
        )

    def forget_errors(self) -> None:
        """Empty the rolling error window (a slow bus's first contact starts each try afresh)."""
        self._window.clear()

    def _trim_window(self, now_ns: int) -> None:
        horizon = now_ns - int(self.budget.window_s * 1e9)
        while self._window and self._window[0] < horizon:
            self._window.popleft()

    def _count(self, exc: _Attempt, what: str) -> None:
        if exc.result == COMM_RX_TIMEOUT:
            self.timeouts += 1
        elif exc.result == COMM_RX_CORRUPT:
            self.corrupt += 1
        else:
            self.other_errors += 1
        self.last_error = f"{what}: {exc.text} (IDs {exc.ids})"
        now = time.monotonic_ns()
        self._window.append(now)
        self._trim_window(now)

    def result_text(self, result: int) -> str:
        return self.ph.getTxRxResult(result) or f"SDK result {result}"

    def _run(self, what: str, attempt: Callable[[], T], *, retries: int | None = None, budgeted: bool = True) -> T:
        """Call ``attempt`` until it succeeds, retrying transient failures within the budget."""
        tries = 1 + (self.budget.retries_per_tick if retries is None else retries)
        self.transactions += 1
        last: _Attempt | None = None
        for k in range(tries):
            if k and budgeted:
                self.retries += 1
            self.port.is_using = False  # one owner: a transaction interrupted earlier must not wedge the port
            try:
                return attempt()
            except _Attempt as exc:
                last = exc
                if not budgeted:
                    if self.settle_s > _SETTLE_S:  # a slow bus being contacted: let late answers pass
                        self._drain_late_replies()
                    continue
                self._count(exc, what)
                if exc.result not in _TRANSIENT:
                    break
                self._drain_late_replies()
                if len(self._window) > self.budget.max_errors_in_window:
                    self.failures += 1
                    raise ErrorBudgetExceeded(
                        f"{what} on {self.port_path}: {len(self._window)} bus errors in the last "
                        f"{self.budget.window_s:g} s exceed the error budget "
                        f"({self.budget.max_errors_in_window}); last: {exc.text} from IDs {exc.ids}. "
                        + self._hint_budget(),
                        self.port_path,
                        exc.ids,
                        exc.text,
                    ) from None
            except (serial.SerialException, OSError, termios.error) as exc:
                self.failures += 1
                self.last_error = f"{what}: {exc}"
                present = ", ".join(present_serial_devices()) or "none"
                raise BusCommunicationError(
                    f"{what} on {self.port_path}: the serial device failed ({exc}); "
                    + (
                        "this pty is an emulated bus: did its `igbt emulate` exit? Restart it, then this agent"
                        if self.emulated
                        else f"was the adapter unplugged? Serial devices present now: {present}. Reconnect it "
                        "and restart"
                    ),
                    self.port_path,
                    [],
                    str(exc),
                ) from exc
        assert last is not None
        self.failures += 1
        raise BusCommunicationError(
            f"{what} on {self.port_path} failed after {tries} attempt(s): {last.text} from IDs "
            f"{last.ids}. " + self._hint_no_answer(),
            self.port_path,
            last.ids,
            last.text,
        )

    def _hint_no_answer(self) -> str:
        if self.emulated:
            return (
                "This pty is an emulated bus: is its `igbt emulate` still running, with the same rig "
                "config? On a loaded machine it can starve for CPU and answer too late"
            )
        return (
            "Check the motors are powered and daisy-chained, their IDs and baud rate "
            f"(`igbt scan --port {self.port_path}`), and the cable"
        )

    def _hint_budget(self) -> str:
        if self.emulated:
            return (
                "This pty is an emulated bus: its `igbt emulate` answers late or not at all, which on a "
                "loaded machine means it starves for CPU; lower the load or the arms' rate_hz"
            )
        return (
            "Check the cable and connectors of the daisy chain, the power supply, and that the USB "
            f"latency timer is 1 ms (`igbt doctor --port {self.port_path}`)"
        )

    def _drain_late_replies(self) -> None:
        """After a timeout or a corrupt reply, let any late reply arrive (``settle_s``) and throw it away.

        Otherwise the reply to the failed request could be taken for the reply to the
        retry (same ID, same length, another register): a wrong value, silently.
        """
        time.sleep(self.settle_s)
        try:
            self.port.clearPort()
        except (serial.SerialException, OSError, termios.error):
            pass

    def _status(self, dxl_id: int, error: int, what: str) -> None:
        """Raise MotorStatusError for a status packet error (the ALERT bit alone is not one)."""
        code = error & ~STATUS_ALERT_BIT
        if code:
            try:
                name = StatusError(code).name
            except ValueError:
                name = f"error {code}"
            raise MotorStatusError(
                f"{what}: motor ID {dxl_id} on {self.port_path} answered {name} "
                f"({self.ph.getRxPacketError(code)}). For a write: is the value in range and, for "
                "an EEPROM register, is the torque off?",
                self.port_path,
                dxl_id,
                error,
            )

    # -- single-motor transactions --------------------------------------------
    def ping(self, dxl_id: int, retries: int = 1) -> int | None:
        """Model number of ``dxl_id``, or None when nothing answers (not budgeted)."""
        txpacket = [0] * 10
        txpacket[PKT_ID] = dxl_id
        txpacket[PKT_LENGTH_L], txpacket[PKT_LENGTH_H] = 3, 0
        txpacket[PKT_INSTRUCTION] = INST_PING

        def attempt() -> int:
            # As for reads: the SDK's ping takes any status packet from this ID as the answer, and a
            # late answer to a read would give its data bytes as the "model number".
            rx, result, _ = self.ph.txRxPacket(self.port, list(txpacket))
            if result != COMM_SUCCESS:
                raise _Attempt(result, self.result_text(result), [dxl_id])
            if rx[PKT_LENGTH_L] + (rx[PKT_LENGTH_H] << 8) != _PING_STATUS_LENGTH:
                self.corrupt += 1
                raise _Attempt(
                    COMM_RX_CORRUPT,
                    "status packet of the wrong length for a ping (a late answer to an earlier request?)",
                    [dxl_id],
                )
            return rx[PKT_PARAMETER0 + 1] | (rx[PKT_PARAMETER0 + 2] << 8)

        try:
            return self._run(f"ping ID {dxl_id}", attempt, retries=retries, budgeted=False)
        except BusCommunicationError as exc:
            if exc.ids:
                self.failures -= 1  # a missing ID is an answer, not a bus failure
                return None
            raise

    def read(self, dxl_id: int, address: int, size: int, *, signed: bool = False, what: str = "read") -> int:
        """Read one register (1, 2 or 4 bytes) of one motor."""
        data = self.read_bytes(dxl_id, address, size, what=what)
        return int.from_bytes(data, "little", signed=signed)

    def read_bytes(self, dxl_id: int, address: int, length: int, *, what: str = "read") -> bytes:
        """Read ``length`` bytes from ``address`` of one motor."""
        label = f"{what} ID {dxl_id} address {address}"

        txpacket = [0] * 14
        txpacket[PKT_ID] = dxl_id
        txpacket[PKT_LENGTH_L], txpacket[PKT_LENGTH_H] = 7, 0
        txpacket[PKT_INSTRUCTION] = INST_READ
        txpacket[PKT_PARAMETER0 : PKT_PARAMETER0 + 4] = [address & 0xFF, address >> 8, length & 0xFF, length >> 8]

        def attempt() -> bytes:
            # The SDK's readTxRx takes any status packet from this ID as the answer. A late
            # answer to an earlier request of another size would then be read as this
            # register (its CRC bytes as data): check the status packet's own length.
            rx, result, _ = self.ph.txRxPacket(self.port, list(txpacket))
            if result != COMM_SUCCESS:
                raise _Attempt(result, self.result_text(result), [dxl_id])
            if rx[PKT_LENGTH_L] + (rx[PKT_LENGTH_H] << 8) != length + 4:
                raise _Attempt(
                    COMM_RX_CORRUPT,
                    "status packet of the wrong length (a late answer to an earlier request?)",
                    [dxl_id],
                )
            self._status(dxl_id, rx[PKT_ERROR], label)
            return bytes(rx[PKT_PARAMETER0 + 1 : PKT_PARAMETER0 + 1 + length])

        return self._run(label, attempt)

    def write(self, dxl_id: int, address: int, size: int, value: int, *, what: str = "write") -> None:
        """Write one register of one motor and check its status packet."""
        data = list(int(value).to_bytes(size, "little", signed=value < 0))
        label = f"{what} ID {dxl_id} address {address} = {value}"

        def attempt() -> None:
            result, error = self.ph.writeTxRx(self.port, dxl_id, address, size, data)
            if result != COMM_SUCCESS:
                raise _Attempt(result, self.result_text(result), [dxl_id])
            self._status(dxl_id, error, label)

        self._run(label, attempt)

    def reboot(self, dxl_id: int) -> None:
        def attempt() -> None:
            result, error = self.ph.reboot(self.port, dxl_id)
            if result != COMM_SUCCESS:
                raise _Attempt(result, self.result_text(result), [dxl_id])
            self._status(dxl_id, error, f"reboot ID {dxl_id}")

        self._run(f"reboot ID {dxl_id}", attempt)

    # -- group transactions ----------------------------------------------------
    def sync_read(self, ids: Sequence[int], address: int, length: int, *, fast: bool) -> tuple[list[bytes], list[int]]:
        """One (Fast) Sync Read: each motor's ``length`` bytes and status error byte, in ``ids`` order."""
        label = f"{'fast ' if fast else ''}sync read of {length} bytes at {address}"
        fn = (
            (lambda: self._fast_sync_read(ids, address, length))
            if fast
            else (lambda: self._plain_sync_read(ids, address, length))
        )
        return self._run(label, fn)

    def _plain_sync_read(self, ids: Sequence[int], address: int, length: int) -> tuple[list[bytes], list[int]]:
        ids = list(ids)
        result = self.ph.syncReadTx(self.port, address, length, ids, len(ids), False)
        if result != COMM_SUCCESS:
            raise _Attempt(result, self.result_text(result), ids)
        datas, errors = [], []
        for dxl_id in ids:
            data, result, error = self.ph.readRx(self.port, dxl_id, length)
            if result != COMM_SUCCESS:
                raise _Attempt(result, self.result_text(result), [dxl_id])
            if len(data) != length:
                raise _Attempt(COMM_RX_CORRUPT, "short status packet", [dxl_id])
            datas.append(bytes(data))
            errors.append(error)
        return datas, errors

    def _fast_sync_read(self, ids: Sequence[int], address: int, length: int) -> tuple[list[bytes], list[int]]:
        key = (tuple(ids), address, length)
        request = self._requests.get(key)
        if request is None:
            request = self._requests[key] = frames.fast_sync_read_packet(address, length, key[0])
        ids = list(key[0])
        self.port.clearPort()  # a late answer to an earlier request must not be taken for this one
        self._send(request, ids)
        self.port.setPacketTimeout(frames.fast_sync_read_timeout_bytes(length, len(ids)))
        packet = self._receive(BROADCAST_ID, ids)
        if packet[_PKT_ID] != BROADCAST_ID:
            raise _Attempt(COMM_RX_CORRUPT, f"fast sync read reply from ID {packet[_PKT_ID]}", ids)
        seg = length + 4  # error, id, data, per-motor CRC (the last one is the packet CRC)
        expected = seg * len(ids) - 2
        if packet[_PKT_LEN_L] + 256 * packet[_PKT_LEN_H] - 3 > expected:
            packet = frames.unstuff_packet(packet)  # a byte-stuffed reply (FF FF FD -> FF FF FD FD)
        body = packet[_PKT_PARAM0:-2]
        if (len(body) + 2) % seg:
            raise _Attempt(COMM_RX_CORRUPT, f"fast sync read reply of {len(body)} bytes, expected {expected}", ids)
        slots: dict[int, tuple[int, bytes]] = {}
        for start in range(0, len(body), seg):
            slots[body[start + 1]] = (body[start], body[start + 2 : start + 2 + length])
        missing = [i for i in ids if i not in slots]
        if missing:
            # A valid packet without some slots: those motors did not answer.
            if len(slots) + len(missing) != len(ids):
                raise _Attempt(COMM_RX_CORRUPT, f"fast sync read reply holds IDs {sorted(slots)}, expected {ids}", ids)
            raise _Attempt(
                COMM_RX_TIMEOUT,
                f"{self.result_text(COMM_RX_TIMEOUT)} (no fast sync read slot from IDs {missing})",
                missing,
            )
        return [slots[i][1] for i in ids], [slots[i][0] for i in ids]

    def _send(self, packet: bytes, ids: Sequence[int]) -> None:
        if self.port.writePort(packet) != len(packet):
            raise _Attempt(COMM_TX_FAIL, self.result_text(COMM_TX_FAIL), ids)

    def _receive(self, max_id: int, ids: Sequence[int]) -> bytes:
        """One status packet within the port's packet timeout, by the SDK's rules (frames.StatusScan)."""
        port, scan, received = self.port, frames.StatusScan(max_id), False
        while True:
            data = port.readPort(scan.missing)
            if data:
                received = True
                packet = scan.feed(data)
                if packet is not None:
                    break
            if port.isPacketTimeout():
                result = COMM_RX_CORRUPT if received else COMM_RX_TIMEOUT
                raise _Attempt(result, self.result_text(result), ids)
        if not scan.crc_ok(packet):
            raise _Attempt(COMM_RX_CORRUPT, self.result_text(COMM_RX_CORRUPT), ids)
        return packet

    def sync_write(self, ids: Sequence[int], address: int, length: int, param: bytes) -> None:
        """One Sync Write (no status packets); ``param`` is ``[ID, length data bytes]`` per motor."""
        self.sync_writes([(ids, address, length, param)])

    def sync_writes(self, writes: Sequence[tuple[Sequence[int], int, int, bytes]]) -> None:
        """Sync Writes back to back in one ``write`` (a bus of mixed models needs two or three a tick).

        On the wire this is the same bytes as writing them one after the other: a Sync Write has
        no status packet, so nothing answers in between.
        """
        if len(writes) == 1:
            label = f"sync write of {writes[0][2]} bytes at {writes[0][1]}"
        else:
            label = "sync writes of " + ", ".join(f"{n} bytes at {a}" for _, a, n, _ in writes)
        data = b"".join(frames.sync_write_packet(a, n, param) for _, a, n, param in writes)
        ids = sorted({i for w in writes for i in w[0]})
        self._run(label, lambda: self._send(data, ids))
