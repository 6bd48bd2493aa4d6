"""The Dynamixel bus driver: one port, its motors, one read and one write per tick, in SI units.

Usage::

    with DynamixelBus(config) as bus:              # opens, checks IDs/models/firmware
        bus.set_operating_mode(OperatingMode.CURRENT_BASED_POSITION)   # safe: Goal = Present
        while running:
            state = bus.read()                     # one (Fast) Sync Read: current, velocity, position
            bus.write(q_rad=goal, current_a=limit) # one Sync Write of the goal block
    # close(): torque off (optional), watchdog cleared, port closed; idempotent

Raw register units never leave this module (and units.py). Motor facts come from
agents/dynamixel/table.py. Transient bus errors are retried within the configured
error budget by agents/dynamixel/transport.py; past it a BusCommunicationError is raised.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple, TypeVar

import msgspec
import numpy as np

from agents.dynamixel import hardware_errors
from agents.dynamixel.blocks import Block, sync_payload_index
from agents.dynamixel.config import BusConfig
from agents.dynamixel.errors import BusCommunicationError, MotorMismatchError
from agents.dynamixel.goal_codec import GoalCodec, codec, encode
from agents.dynamixel.modes import OperatingMode
from agents.dynamixel.port import LockedPortHandler, open_port
from agents.dynamixel.probe import check_motors
from agents.dynamixel.table import STATUS_ALERT_BIT, Register, get_model
from agents.dynamixel.transport import BusStats, Transport
from agents.dynamixel.units import JointUnits
from agents.errors import IgbtError

_STATE_REGS = ("present_velocity", "present_position")
_GOAL_REGS = ("goal_pwm", "goal_current", "goal_velocity", "profile_acceleration", "profile_velocity", "goal_position")
_WATCHDOG_UNIT_MS = 20

SILENT_BUS_S = 5.0
"""First contact: how long a bus that sends back nothing at all is tried (4 tries at least) before it
is called missing (an emulator starved of CPU can be silent for seconds)."""
FIRST_CONTACT_BACKOFF_S = (0.05, 1.0)
"""First contact: the wait after the first failed try, doubling up to the second value."""
FIRST_CONTACT_MAX_EXTRA_MS = 500.0
"""First contact: the widest extra answer window (on top of the port's own)."""
_DEFAULT_SETTLE_S = 0.002
T = TypeVar("T")
logger = logging.getLogger(__name__)


def _say(log: Callable[[str], None] | None, level: int, message: str) -> None:
    """A first-contact message: this module's log record, and the caller's ``log`` hook too, if given."""
    logger.log(level, "%s", message)
    if log is not None:
        log(message)


_CURRENT_MODES = frozenset({int(OperatingMode.CURRENT), int(OperatingMode.CURRENT_BASED_POSITION)})


@dataclass(frozen=True, slots=True)
class JointState:
    """One tick's reading of every joint, SI units, arrays of shape (n_joints,)."""

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    current_a: np.ndarray  # NaN for joints without current sensing
    load_percent: np.ndarray  # Present Load for joints without current sensing, else NaN
    alert: np.ndarray  # bool: the status packet's ALERT bit (hardware error latched)
    stamp_ns: int  # time.monotonic_ns() when the reply was complete


class _SyncWrite(NamedTuple):
    """One Sync Write of a tick: the motors' IDs, the address run [lo, hi), where its parameters
    sit in the bus's wire buffer (blocks.sync_payload_index)."""

    ids: list[int]
    lo: int
    hi: int
    param_index: np.ndarray


class DynamixelBus:
    """Driver of the motors on one serial port; see the module docstring."""

    def __init__(self, config: BusConfig) -> None:
        self.config = config
        self.joints = config.joints
        self.names = [j.name for j in config.joints]
        self.ids = [j.dxl_id for j in config.joints]
        self.models = [get_model(j.model) for j in config.joints]
        self.units = JointUnits(config.joints, self.models)
        self.n = len(self.ids)
        self._read = Block(self.models, ["present_current", "present_load", *_STATE_REGS])
        self._goal_block = Block(self.models, _GOAL_REGS)
        # The IDs, then the cached goals (raw, one row per motor): a tick's Sync Write parameters
        # are one take() from this buffer.
        self._wire = np.zeros(self.n * (1 + self._goal_block.length), dtype=np.uint8)
        self._wire[: self.n] = self.ids
        self._goal = self._wire[self.n :].view(self._goal_block.dtype)
        self._pos_bounds_raw: tuple[np.ndarray, np.ndarray] | None = None  # see _position_bounds
        self._goal_codecs: dict[str, GoalCodec] | None = None  # see _codecs
        self._writes: dict[tuple[int, int], list[_SyncWrite]] = {}
        self._pos_limit_raw = np.zeros((2, self.n), dtype=np.int64)  # Min/Max Position Limit
        self._tx: Transport | None = None
        self._last_tx: Transport | None = None
        self._port: LockedPortHandler | None = None
        self.fast_sync_read = False
        self.patient_extra_ms = 0.0
        """The extra answer window the last first contact needed (see :meth:`patiently`)."""
        self.firmware = [0] * self.n
        self.operating_modes: list[OperatingMode | int] = [OperatingMode.POSITION] * self.n
        self.torque_enabled = np.zeros(self.n, dtype=bool)
        self._in_position_mode = np.ones(self.n, dtype=bool)
        self.current_limit_a = np.full(self.n, np.nan)
        self._current_limit_raw = np.zeros(self.n, dtype=np.int64)
        self._pwm_limit_raw = np.zeros(self.n, dtype=np.int64)

    # -- lifecycle -------------------------------------------------------------
    @property
    def port(self) -> str:
        return self.config.port

    @property
    def connected(self) -> bool:
        return self._tx is not None

    @property
    def pwm_limit_frac(self) -> np.ndarray:
        """PWM Limit (address 36) of each joint as a duty fraction (read at connect)."""
        return np.abs(self.units.raw_to_pwm_frac(self._pwm_limit_raw))

    def __enter__(self) -> DynamixelBus:
        if not self.connected:
            self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _transport(self) -> Transport:
        if self._tx is None:
            raise IgbtError(
                f"the bus on {self.port} is not connected; call connect() (or use "
                "`with DynamixelBus(config) as bus:`) first"
            )
        return self._tx

    def _port_handler(self) -> LockedPortHandler:
        if self._port is None:
            raise IgbtError(f"the port {self.port} is not open; call connect() first")
        return self._port

    def connect(
        self,
        *,
        patience_s: float = 0.0,
        silent_s: float = SILENT_BUS_S,
        stop: threading.Event | None = None,
        log: Callable[[str], None] | None = None,
    ) -> None:
        """Open the port, check every configured motor, read limits, arm the watchdog.

        With ``patience_s`` > 0 (a process's first contact with its bus) a bus that answers late,
        garbled or in part is tried again with backoff and a widening answer window for up to
        ``patience_s``; a silent one (not one byte back) for ``silent_s`` only; motors that answer
        with another model or firmware, or IDs that stay silent while the others answer, fail as
        soon as two clean tries in a row (nothing late or garbled) agree. A missing or unusable
        port fails at once. ``stop`` ends the waiting early (the last error is raised). Each retry is
        logged (a warning; the success after retries: info) and also given to ``log``, if given.
        """
        if self.connected:
            return
        cfg = self.config
        port = self._port = open_port(cfg.port, cfg.baud_rate_bps)
        try:
            if patience_s > 0:
                self._first_contact(patience_s, silent_s, stop, log)
            else:
                self._connect_once(Transport(port, cfg.port, cfg.error_budget), cfg)
        except BaseException:
            self._tx = None
            port.closePort()
            self._port = None
            raise

    def _connect_once(self, tx: Transport, cfg: BusConfig, list_bus: bool = True) -> None:
        """One try: check the motors (with ``cfg``'s probing), gains, limits, watchdog."""
        try:
            self.firmware = check_motors(tx, cfg, self.models, list_bus=list_bus)
            self._tx = self._last_tx = tx
            for k in range(self.n):
                self._write_gains(k)
                self._refresh(k)
            self.fast_sync_read = cfg.use_fast_sync_read and all(
                fw >= m.fast_sync_read_min_firmware for fw, m in zip(self.firmware, self.models)
            )
            self.arm_watchdog()
        except BaseException:
            self._tx = None
            raise

    def _first_contact(
        self, patience_s: float, silent_s: float, stop: threading.Event | None, log: Callable[[str], None] | None
    ) -> None:
        """:meth:`connect` with patience (see there). Every try gets a fresh error budget; between
        tries the late answers are thrown away and counted as signs of a slow (not missing) bus."""
        cfg, port = self.config, self._port_handler()
        # Probing other rates waits for the verdict; one ping per ID and try (the tries are the retries).
        quiet = msgspec.structs.replace(cfg, probe_other_baud_rates=False, ping_retries=0)
        base_extra_ms = port.extra_timeout_ms
        rx0 = port.rx_bytes
        t0 = time.monotonic()
        delay_s, tries, clean_misses, last = FIRST_CONTACT_BACKOFF_S[0], 0, 0, None
        try:
            while True:
                tries += 1
                # A wider answer window each try (+0, 50, 150, 350, 500 ms): a late answer is then
                # taken as the answer instead of passing for the answer to the next request.
                port.extra_timeout_ms = base_extra_ms + _widening_ms(tries)
                tx = Transport(port, cfg.port, cfg.error_budget)
                late = 0
                tx.settle_s = self._settle_s(port)
                try:
                    self._connect_once(tx, quiet, list_bus=False)
                    self.patient_extra_ms = port.extra_timeout_ms - base_extra_ms
                    if tries > 1:
                        _say(
                            log,
                            logging.INFO,
                            f"the bus on {cfg.port} answered at try {tries}, after {time.monotonic() - t0:.1f} s",
                        )
                    return
                except MotorMismatchError as exc:
                    # Missing IDs, another model or firmware: believed when two clean tries in a row
                    # (nothing late, nothing garbled, some motor answering) say the same; on a slow bus
                    # a late answer to an earlier request can pass for a ping's answer (a "model").
                    late = self._late(port)
                    heard = port.rx_bytes > rx0
                    clean = (
                        not late
                        and tx.timeouts == 0
                        and tx.corrupt == 0
                        and (len(exc.missing) < self.n or bool(exc.wrong))
                    )
                    outcome = (tuple(exc.missing), tuple(exc.wrong), str(exc))
                    clean_misses = clean_misses + 1 if clean and (clean_misses == 0 or outcome == last) else int(clean)
                    last = outcome
                    elapsed = time.monotonic() - t0
                    verdict = None
                    if clean_misses >= 2:  # the same clean answer twice: that is what is on the bus
                        verdict = ""
                    elif not heard and elapsed >= silent_s and tries >= 4:
                        verdict = (
                            f"nothing at all answers on {cfg.port} at {cfg.baud_rate_bps} bps (not one "
                            f"byte in {elapsed:.1f} s, {tries} tries): "
                        )
                    elif elapsed >= patience_s or (stop is not None and stop.is_set()):
                        verdict = (
                            f"the bus on {cfg.port} answered, but late or garbled ({tries} tries in "
                            f"{elapsed:.1f} s; an overloaded machine or a bad cable?): "
                        )
                    if verdict is not None:
                        final = verdict.startswith("the bus")
                        if not heard:  # a silent bus: probe the other rates with a moderate window
                            port.extra_timeout_ms = base_extra_ms + _widening_ms(2)
                        if self._verdict(cfg, verdict, rx0, final=final, expected=last if heard else None):
                            return
                    what = ""
                    if heard:
                        what = "; ".join(
                            text
                            for ids, text in (
                                (exc.missing, f"IDs {exc.missing} do not answer"),
                                (exc.wrong, f"IDs {exc.wrong} answer as another model or firmware"),
                            )
                            if ids
                        )
                except BusCommunicationError as exc:
                    if not exc.ids:
                        raise  # the serial device itself failed (unplugged): not a slow bus
                    clean_misses, last = 0, None
                    late = self._late(port)
                    elapsed = time.monotonic() - t0
                    if elapsed >= patience_s or (stop is not None and stop.is_set()):
                        raise BusCommunicationError(
                            f"the bus on {cfg.port} answers, but late or garbled: {tries} tries in "
                            f"{elapsed:.1f} s failed (answer window widened to "
                            f"+{port.extra_timeout_ms:.0f} ms); last: {exc}. Is the machine overloaded "
                            "(`uptime`)? Retry when it is quieter, or check the cable and the USB latency "
                            f"timer with `igbt doctor --port {cfg.port}`",
                            cfg.port,
                            exc.ids,
                            exc.result_text,
                        ) from None
                    what = exc.result_text or str(exc)
                if what:
                    _say(
                        log,
                        logging.WARNING,
                        f"the bus on {cfg.port} is slow to answer (try {tries}: {what}"
                        f"{f'; {late} late bytes' if late else ''}); trying again in "
                        f"{delay_s:.2f} s",
                    )
                else:
                    _say(
                        log,
                        logging.WARNING,
                        f"nothing answers on {cfg.port} yet (try {tries}); trying again in {delay_s:.2f} s",
                    )
                if stop is not None:
                    stop.wait(delay_s)  # once set, the next failure raises
                else:
                    time.sleep(delay_s)
                self._quiet(port)
                delay_s = min(delay_s * 2, FIRST_CONTACT_BACKOFF_S[1])
        finally:
            port.extra_timeout_ms = base_extra_ms
            if self._tx is not None:
                self._tx.settle_s = _DEFAULT_SETTLE_S

    @staticmethod
    def _settle_s(port: LockedPortHandler) -> float:
        """How long a late answer may take on ``port`` now: its answer window (about 35 ms + extra)."""
        return (35.0 + port.extra_timeout_ms) / 1000.0

    def _late(self, port: LockedPortHandler) -> int:
        """Bytes that arrive within one answer window after a failed try (late answers), thrown away."""
        time.sleep(self._settle_s(port))
        return port.discard_input()

    def _quiet(self, port: LockedPortHandler, max_s: float = 3.0) -> None:
        """Wait until the line stays quiet for one answer window (late answers thrown away), at most ``max_s``."""
        deadline = time.monotonic() + max_s
        while port.discard_input() and time.monotonic() < deadline:
            time.sleep(self._settle_s(port))

    def patiently(
        self,
        what: str,
        fn: Callable[[], T],
        *,
        patience_s: float,
        stop: threading.Event | None = None,
        log: Callable[[str], None] | None = None,
    ) -> T:
        """``fn()``, an idempotent sequence on this connected bus (e.g. the arming right after the
        first contact), tried again while the bus answers late or garbled, as the first contact
        does: backoff, late answers let through and thrown away, the answer window widened (at
        least as wide as the first contact needed), a fresh error window; for up to ``patience_s``.
        A failure that names no motor (the device failed) or a motor's own error is raised at once.
        """
        tx, port = self._transport(), self._port_handler()
        base_extra_ms, base_settle_s = port.extra_timeout_ms, tx.settle_s
        t0 = time.monotonic()
        delay_s, tries = FIRST_CONTACT_BACKOFF_S[0], 0
        try:
            while True:
                tries += 1
                port.extra_timeout_ms = base_extra_ms + max(self.patient_extra_ms, _widening_ms(tries))
                tx.settle_s = (
                    max(base_settle_s, self._settle_s(port)) if tries > 1 or self.patient_extra_ms else base_settle_s
                )
                try:
                    return fn()
                except BusCommunicationError as exc:
                    if not exc.ids or time.monotonic() - t0 >= patience_s or (stop is not None and stop.is_set()):
                        raise
                    late = self._late(port)
                    _say(
                        log,
                        logging.WARNING,
                        f"{what} on a slow bus (try {tries}: {exc.result_text}"
                        f"{f'; {late} late bytes' if late else ''}); trying again in "
                        f"{delay_s:.2f} s",
                    )
                if stop is not None:
                    stop.wait(delay_s)
                else:
                    time.sleep(delay_s)
                self._quiet(port)
                tx.forget_errors()
                delay_s = min(delay_s * 2, FIRST_CONTACT_BACKOFF_S[1])
        finally:
            port.extra_timeout_ms, tx.settle_s = base_extra_ms, base_settle_s

    def _verdict(self, cfg: BusConfig, prefix: str, rx0: int, final: bool, expected: tuple | None) -> bool:
        """The last look before giving up: the full check (other baud rates probed if the config
        allows: BaudRateError; what answers a broadcast ping), its MotorMismatchError raised with
        ``prefix``. True when the motors answer after all (connected); False when, unless ``final``,
        the bus turns out slow rather than missing: it answered garbled, a silent bus (no byte since
        ``rx0``) sent something back at last, or the missing / wrong IDs are not the ``expected``
        ones of the tries before: to be tried again."""
        port = self._port_handler()
        silent = port.rx_bytes == rx0
        tx = Transport(port, cfg.port, cfg.error_budget)
        tx.settle_s = self._settle_s(port)
        try:
            self._connect_once(tx, cfg)
            return True
        except MotorMismatchError as exc:
            if not final and silent and port.rx_bytes > rx0:
                return False
            if not final and expected is not None and (tuple(exc.missing), tuple(exc.wrong)) != expected[:2]:
                return False
            raise MotorMismatchError(f"{prefix}{exc}", exc.port, exc.missing, exc.wrong) from None
        except BusCommunicationError as exc:
            if final or not exc.ids:
                raise
            return False

    def _set_mode(self, k: int, value: int) -> None:
        self.operating_modes[k] = _mode(int(value))
        self._in_position_mode[k] = int(value) == OperatingMode.POSITION
        self._pos_bounds_raw = None
        self._goal_codecs = None

    def _position_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Goal Position bounds in ticks: the joint limits, and Min/Max Position Limit in Position mode."""
        if self._pos_bounds_raw is None:
            lo, hi = self.units.raw_bounds(self.units.min_rad, self.units.max_rad)
            pos = self._in_position_mode
            lo = np.where(pos, np.clip(lo, self._pos_limit_raw[0], self._pos_limit_raw[1]), lo)
            hi = np.where(pos, np.clip(hi, self._pos_limit_raw[0], self._pos_limit_raw[1]), hi)
            self._pos_bounds_raw = (lo, hi)
        return self._pos_bounds_raw

    def _reg(self, k: int, name: str) -> Register:
        return self.models[k].reg(name)

    def _read_reg(self, k: int, name: str) -> int:
        r = self._reg(k, name)
        return self._transport().read(
            self.ids[k], r.address, r.size, signed=r.signed, what=f"read {name} of joint {self.names[k]!r}"
        )

    def _write_reg(self, k: int, name: str, value: int) -> None:
        r = self._reg(k, name)
        self._transport().write(
            self.ids[k], r.address, r.size, int(value), what=f"write {name} of joint {self.names[k]!r}"
        )

    def _write_gains(self, k: int) -> None:
        """The joint's configured position gains (RAM: lost at reboot or power-off)."""
        for name, value in self.config.joints[k].position_gains().items():
            self._write_reg(k, name, value)

    def position_gains(self, joint: str | int) -> dict[str, int]:
        """Position P, I and D Gain as the motor has them now (raw register units)."""
        k = self._indices([joint])[0]
        return {n: self._read_reg(k, n) for n in ("position_p_gain", "position_i_gain", "position_d_gain")}

    def _refresh(self, k: int) -> None:
        """Re-read one motor's mode, torque, limits and goal block (connect, reboot, mode change)."""
        m = self.models[k]
        self._set_mode(k, self._read_reg(k, "operating_mode"))
        self.torque_enabled[k] = bool(self._read_reg(k, "torque_enable"))
        self._pwm_limit_raw[k] = self._read_reg(k, "pwm_limit")
        self._pos_limit_raw[0, k] = self._read_reg(k, "min_position_limit")
        self._pos_limit_raw[1, k] = self._read_reg(k, "max_position_limit")
        self._pos_bounds_raw = None
        self._goal_codecs = None
        if m.has("current_limit"):
            self._current_limit_raw[k] = self._read_reg(k, "current_limit")
            self.current_limit_a[k] = self._current_limit_raw[k] * self.units.current_unit_a[k]
        for name in self._goal_block.regs:
            if m.has(name):
                self._goal[name][k] = self._read_reg(k, name)

    def close(self, torque_off: bool | None = None) -> None:
        """Torque off (default: config.torque_off_on_close), clear the watchdog, close. Idempotent."""
        tx, self._tx = self._tx, None
        if tx is None:
            return
        off = self.config.torque_off_on_close if torque_off is None else torque_off
        try:
            for k, dxl_id in enumerate(self.ids):
                try:
                    if off:
                        r = self._reg(k, "torque_enable")
                        tx.write(dxl_id, r.address, r.size, 0, what="torque off at close")
                        self.torque_enabled[k] = False
                    if self.config.watchdog_ms is not None:
                        r = self._reg(k, "bus_watchdog")
                        tx.write(dxl_id, r.address, r.size, 0, what="clear watchdog at close")
                except IgbtError:
                    continue  # best effort: the port is closed below regardless
        finally:
            port, self._port = self._port, None
            if port is not None:  # open while a transport is (connect() closes it on failure)
                port.closePort()

    # -- watchdog ----------------------------------------------------------------
    def arm_watchdog(self) -> None:
        """Write Bus Watchdog (98) = ceil(watchdog_ms / 20 ms), or 0 when the config has none.

        Writing 0 first also clears a tripped watchdog (which reads -1 and blocks goals).
        """
        ms = self.config.watchdog_ms
        units = 0 if ms is None else max(1, math.ceil(ms / _WATCHDOG_UNIT_MS))
        for k in range(self.n):
            self._write_reg(k, "bus_watchdog", 0)
            if units:
                self._write_reg(k, "bus_watchdog", units)

    def watchdog_tripped(self) -> np.ndarray:
        """Per joint: True when Bus Watchdog fired (reads -1): the motor stopped and ignores
        goals (Sync Writes have no status, so they are dropped silently) until
        arm_watchdog() clears it."""
        out = np.zeros(self.n, dtype=bool)
        for k in range(self.n):
            value = self._read_reg(k, "bus_watchdog")
            out[k] = value < 0 or value == 0xFF
        return out

    # -- one tick ----------------------------------------------------------------
    def read(self) -> JointState:
        """One (Fast) Sync Read of present current/load, velocity and position, in SI units."""
        blk = self._read
        datas, errors = self._transport().sync_read(self.ids, blk.start, blk.length, fast=self.fast_sync_read)
        stamp = time.monotonic_ns()
        rec = blk.decode(b"".join(datas))
        u = self.units
        sense = rec["present_current" if "present_current" in blk.regs else "present_load"]
        return JointState(
            q_rad=u.ticks_to_rad(rec["present_position"]),
            dq_rad_s=u.raw_to_rad_s(rec["present_velocity"]),
            current_a=u.raw_to_current_a(sense),
            load_percent=u.raw_to_load_percent_unsensed(sense),
            alert=np.array([(e & STATUS_ALERT_BIT) != 0 for e in errors]),
            stamp_ns=stamp,
        )

    def _codecs(self) -> dict[str, GoalCodec]:
        """How each goal register lands in the wire buffer, with its bounds: Goal Position the joint
        limits (and Min/Max Position Limit in Position mode), Goal Current each motor's Current
        Limit, Goal PWM its PWM Limit. Built once per mode or limit change, not per tick."""
        if self._goal_codecs is None:
            lo_pos, hi_pos = self._position_bounds()
            bounds = {
                "goal_position": (lo_pos, hi_pos),
                "goal_current": (-self._current_limit_raw, self._current_limit_raw),
                "goal_pwm": (-self._pwm_limit_raw, self._pwm_limit_raw),
            }
            blk, out = self._goal_block, {}
            for name, (lo, hi) in bounds.items():
                r = blk.regs.get(name)
                if r is not None:
                    gain, bias = self.units.goal_scale(name)
                    out[name] = codec(gain, bias, lo, hi, self.n + r.address - blk.start, blk.length, r.size)
            self._goal_codecs = out
        return self._goal_codecs

    def write(
        self,
        *,
        q_rad: np.ndarray | None = None,
        current_a: np.ndarray | None = None,
        pwm_frac: np.ndarray | None = None,
    ) -> None:
        """One Sync Write of the goals given (NaN entries keep that joint's previous goal).

        Positions are clamped to the joints' limits (and to Min/Max Position Limit in
        Position mode), currents to each motor's Current Limit (joints without current
        control get 0), PWM to the PWM Limit. The write spans the smallest contiguous
        block holding the commanded goals; registers in between are re-sent with their
        cached values. (Only on a bus mixing models where one lacks a register inside
        that block, XL430's Goal Current, does that model get its own Sync Write.)
        """
        tx = self._transport()
        codecs = self._codecs()
        spans: list[tuple[int, int]] = []
        for name, values in (("goal_pwm", pwm_frac), ("goal_current", current_a), ("goal_position", q_rad)):
            if values is None:
                continue
            c = codecs.get(name)
            if c is None:
                raise IgbtError(
                    f"no motor on {self.port} has {name.replace('_', ' ').title()} "
                    f"({[m.name for m in self.models]}); command "
                    f"{'pwm_frac' if name == 'goal_current' else 'another goal'} instead"
                )
            encode(c, values, self._wire)  # clamped to its bounds; NaN keeps that joint's goal
            r = self._goal_block.regs[name]
            spans.append((r.address, r.size))
        if not spans:
            return
        lo = min(a for a, _ in spans)
        hi = max(a + n for a, n in spans)
        plan = self._writes.get((lo, hi))
        if plan is None:
            blk = self._goal_block
            plan = self._writes[(lo, hi)] = [
                _SyncWrite(
                    [self.ids[k] for k in rows], a, b, sync_payload_index(self.n, blk.length, rows, a, b, blk.start)
                )
                for (a, b), rows in blk.runs(lo, hi).items()
            ]
        # One Sync Write unless models with gaps share the bus; all of them leave in one write.
        wire = self._wire
        tx.sync_writes([(w.ids, w.lo, w.hi - w.lo, wire.take(w.param_index).tobytes()) for w in plan])

    def goal_q_rad(self) -> np.ndarray:
        """The goal positions last written (or read at connect), rad."""
        return self.units.ticks_to_rad(self._goal["goal_position"])

    # -- modes and torque ---------------------------------------------------------
    def _indices(self, joints: Sequence[str | int] | None) -> list[int]:
        if joints is None:
            return list(range(self.n))
        out = []
        for j in joints:
            if isinstance(j, str) and j in self.names:
                out.append(self.names.index(j))
            elif isinstance(j, int) and j in self.ids:
                out.append(self.ids.index(j))
            else:
                raise IgbtError(
                    f"{j!r} is neither a joint name nor a Dynamixel ID on {self.port}; "
                    f"joints: {self.names}, IDs: {self.ids}"
                )
        return out

    def _safe_goals(self, k: int, mode: int) -> None:
        """Goals that make enabling torque harmless in ``mode``; then Goal Position = Present."""
        m = self.models[k]
        if mode == OperatingMode.CURRENT and m.has("goal_current"):
            self._write_reg(k, "goal_current", 0)
        if mode == OperatingMode.PWM:
            self._write_reg(k, "goal_pwm", 0)
        elif self._read_reg(k, "goal_pwm") == 0:
            self._write_reg(k, "goal_pwm", int(self._pwm_limit_raw[k]))  # PWM caps every mode
        self._write_reg(k, "goal_position", self._read_reg(k, "present_position"))

    def set_operating_mode(
        self,
        mode: OperatingMode | int | Sequence[OperatingMode | int],
        joints: Sequence[str | int] | None = None,
        *,
        torque_on: bool = True,
    ) -> None:
        """Change Operating Mode safely: torque off, mode, Goal Position = Present, torque on.

        ``mode`` is one mode for all the selected joints or one per selected joint.
        In Current mode Goal Current is zeroed and in PWM mode Goal PWM before the
        torque comes back; in Current-based Position mode Goal Current (the limit)
        is left as it was, so set it with write() before or right after.
        """
        idx = self._indices(joints)
        modes = [mode] * len(idx) if isinstance(mode, int) else list(mode)
        if len(modes) != len(idx):
            raise IgbtError(f"{len(modes)} modes for {len(idx)} joints on {self.port}")
        for k, md in zip(idx, modes):
            if int(md) in _CURRENT_MODES and not self.models[k].measures_current:
                raise IgbtError(
                    f"joint {self.names[k]!r} (ID {self.ids[k]}, {self.models[k].name}) "
                    f"has no current control, so it cannot run Operating Mode {int(md)}; "
                    "use 3 (position), 4 (extended position) or 16 (PWM)"
                )
        for k, md in zip(idx, modes):
            md = _mode(int(md))
            self._write_reg(k, "torque_enable", 0)
            self.torque_enabled[k] = False
            self._write_reg(k, "operating_mode", int(md))
            self._set_mode(k, md)
            self._write_gains(k)  # a change of mode resets the gains (e-Manual, Operating Mode (11))
        if torque_on:
            self.enable_torque([self.ids[k] for k in idx])
        else:
            for k in idx:
                self._refresh(k)

    def enable_torque(self, joints: Sequence[str | int] | None = None) -> None:
        """Torque on, each joint only after its Goal Position was set to its Present Position."""
        if self.config.watchdog_ms is not None:
            self.arm_watchdog()  # a tripped watchdog would swallow the goals written next
        for k in self._indices(joints):
            self._safe_goals(k, int(self.operating_modes[k]))
            self._write_reg(k, "torque_enable", 1)
            self.torque_enabled[k] = True
            self._refresh(k)

    def disable_torque(self, joints: Sequence[str | int] | None = None) -> None:
        for k in self._indices(joints):
            self._write_reg(k, "torque_enable", 0)
            self.torque_enabled[k] = False

    # -- faults ---------------------------------------------------------------------
    def hardware_error_status(self) -> np.ndarray:
        """Raw Hardware Error Status (address 70) of every joint."""
        return np.array([self._read_reg(k, "hardware_error_status") for k in range(self.n)])

    def hardware_faults(self) -> list[hardware_errors.HardwareFault]:
        """Every set bit of every joint's Hardware Error Status, with its fix."""
        out: list[hardware_errors.HardwareFault] = []
        for k, value in enumerate(self.hardware_error_status()):
            out += hardware_errors.faults(self.names[k], self.ids[k], int(value))
        return out

    def reboot(self, joints: Sequence[str | int] | None = None, timeout_s: float = 2.0) -> None:
        """Reboot motors (clears latched hardware errors; torque comes back off), then re-read them."""
        tx = self._transport()
        idx = self._indices(joints)
        for k in idx:
            tx.reboot(self.ids[k])
        deadline = time.monotonic() + timeout_s
        for k in idx:
            while tx.ping(self.ids[k], retries=0) is None:
                if time.monotonic() > deadline:
                    raise BusCommunicationError(
                        f"ID {self.ids[k]} (joint {self.names[k]!r}) on {self.port} did not come back "
                        f"within {timeout_s:g} s of a reboot; power-cycle it and check its cable",
                        self.port,
                        [self.ids[k]],
                        "no answer after reboot",
                    )
            self._write_gains(k)
            self._refresh(k)
        if self.config.watchdog_ms is not None:
            self.arm_watchdog()

    # -- status -----------------------------------------------------------------------
    def stats(self) -> BusStats:
        """Counters of transactions, retries, timeouts, CRC errors (for status pages)."""
        tx = self._tx or self._last_tx
        if tx is None:
            raise IgbtError(f"the bus on {self.port} was never connected; no counters yet")
        return tx.stats()


def _widening_ms(tries: int) -> float:
    """The extra answer window of a slow bus's try number ``tries``: +0, 50, 150, 350, 500 ms."""
    return min(FIRST_CONTACT_MAX_EXTRA_MS, 50.0 * (2 ** (min(tries, 16) - 1) - 1))


def _mode(value: int) -> OperatingMode | int:
    try:
        return OperatingMode(value)
    except ValueError:
        return value
