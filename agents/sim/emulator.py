"""A Dynamixel Protocol 2.0 bus on a pty, with physics, for the unchanged dynamixel-sdk.

Usage::

    from agents.sim.emulator import Emulator, ServoSpec
    with Emulator([ServoSpec(dxl_id=1, model="XM430-W350")]) as emu:
        port = dynamixel_sdk.PortHandler(emu.port_path)   # 57600 baud by default
        ...

One thread per emulator serves the pty master: it parses instruction packets
(agents/sim/protocol.py), lets each servo execute them (agents/sim/instructions.py,
agents/sim/servo.py) and writes the answers, with fault injection
(agents/sim/faults.py) and optional wire timing. Servos whose Baud Rate register
does not match the baud the client set on the port ignore the traffic.

Clock. The physics (agents/sim/physics.py: one EdgeController per bus at
``edge_rate_hz``, the motor model, the world) runs on the emulator's own clock.
With ``clock="realtime"`` the clock follows the wall clock, in whole edge steps,
but never ahead of an answer. Where the world steps in Python (the URDF arms), a
packet is answered with the physics as it is (at most a step or two old on a
machine that keeps up), and the steps that came due run afterwards, one at a time,
with a look at the pty (``select`` with no wait) before each, so an instruction
that arrives meanwhile waits for at most the step under way. Where the world is in
C too (``BusPhysics.batches``), up to ``_PRE_REPLY_BATCH_STEPS`` due steps run
before the answer in one compiled call (microseconds), the rest after it in calls
of ``_BATCH_STEPS``, and the loop wakes for packets and every ``_IDLE_TICK_S``
instead of every edge step. A starved emulator (a CPU hog beside it) thus answers with
physics a few ms old instead of running a backlog first and timing the client
out; what is left of its answer time is the OS's (scheduling, the pty's kernel
work queue: docs/performance.md, "Emulator answer time under load").
``stats["deferred_steps"]`` counts the steps that were due when an answer went
out, :meth:`Emulator.answer_time_s` gives the answer time inside the emulator.
If the physics falls more than ``max_catchup_s`` behind (a stalled process, or
a machine too slow for ``edge_rate_hz``), the excess is skipped and counted in
``stats["skipped_steps"]``.
With ``clock="manual"`` time only moves in :meth:`Emulator.advance`, for
deterministic tests; packets are still answered at once.
The physics step runs in a compiled core (agents/sim/_physics_core.c) with the numpy
code as its reference and fallback: ``physics_core="c"`` / ``"numpy"``, or the
``IGBT_PHYSICS_CORE`` environment variable (agents/sim/physics.py, ``CORE_ENV``).

Wire timing (``wire_timing=True``): the pty moves bytes instantly, so the emulator
keeps a model of the half-duplex bus: every instruction occupies it for 10 bits
per byte at the client's baud, after whatever was on it before (a Sync Write that
gets no answer still delays the next Read), then each answering servo waits its
Return Delay Time and sends 10 bits per byte. Each answer is written to the pty
when its last byte would have arrived.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import select
import threading
import time
from collections.abc import Iterator
from typing import Literal

import msgspec
import numpy as np

from agents.dynamixel.table import BAUD_RATES, HardwareError, get_model
from agents.errors import ConfigError, IgbtError
from agents.sim.faults import Faults
from agents.sim.instructions import BusLogic, Reply
from agents.sim.physics import BusPhysics, PhysicsCore, World
from agents.sim.protocol import PacketParser, build_fast_status, build_status
from agents.sim.pty_port import PtyPort
from agents.sim.servo import Servo

logger = logging.getLogger(__name__)

__all__ = ["Emulator", "ServoSpec"]

_IDLE_TICK_S = 0.002
_PRE_REPLY_STEPS = 0
"""Physics steps an answer may wait for where the world steps in Python: none; the steps due run
after the answer is out (one step of the URDF arms costs 0.2-0.4 ms of CPU, more on a loaded
machine)."""
_PRE_REPLY_BATCH_STEPS = 8
"""The same where the world is in C too (``BusPhysics.batches``): up to this many due steps run
before the answer, in one compiled call of about 0.4 us a step, so the answer carries the physics
of now and the serving loop need not wake for every edge step (a wake costs ~40 us of CPU: at
2 kHz that was 8 % of a core on an idle bus)."""
_BATCH_STEPS = 64
"""After the answers, the due steps of a world in C run in calls of at most this many, with a
look at the pty between two calls (64 steps: ~25 us)."""
_COALESCE_S = 0.0003
_SPIN_S = 0.0002
_HIST_BIN_S = 0.0001
_HIST_BINS = 200
"""Answer-time histogram: 0.1 ms bins up to 20 ms, and one bin for later answers."""


def _sleep_until(t: float) -> None:
    """Sleep until monotonic time ``t``: coarse sleep, then a short spin for precision."""
    while True:
        left = t - time.monotonic()
        if left <= 0:
            return
        if left > _SPIN_S:
            time.sleep(left - _SPIN_S)


class _Sink:
    """Collects what :meth:`Emulator.serve_bytes` would have written to the pty."""

    def __init__(self) -> None:
        self.data = bytearray()

    def write(self, data: bytes) -> None:
        self.data += data


class ServoSpec(msgspec.Struct, frozen=True, kw_only=True):
    """One servo on the emulated bus."""

    dxl_id: int
    model: str = "XM430-W350"
    joint_index: int | None = None
    """World joint this servo drives; None: its position in the servo list."""
    servos: int = 1
    """Servos on this joint: shadows (not on the bus) follow this one's goals and add their
    torque, so the joint gets ``servos`` times this servo's torque."""


class Emulator:
    """An emulated Dynamixel bus served on a pty (see the module docstring)."""

    def __init__(
        self,
        servos: list[ServoSpec],
        world: World | None = None,
        baud_rate_bps: int = 57600,
        wire_timing: bool = False,
        edge_rate_hz: float = 2000.0,
        *,
        clock: Literal["realtime", "manual"] = "realtime",
        max_catchup_s: float = 0.05,
        physics_core: PhysicsCore | None = None,
    ) -> None:
        if not servos:
            raise ConfigError("an emulated bus needs at least one servo; pass ServoSpec(dxl_id=1, ...)")
        ids = [s.dxl_id for s in servos]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"duplicate Dynamixel IDs on one bus: {ids}; give every servo its own ID")
        for i in ids:
            if not 0 <= i <= 252:
                raise ConfigError(f"Dynamixel ID {i} is out of range; valid IDs are 0..252")
        by_bps = {bps: value for value, bps in BAUD_RATES.items()}
        if baud_rate_bps not in by_bps:
            raise ConfigError(f"baud_rate_bps={baud_rate_bps} is not a Dynamixel baud rate; valid: {sorted(by_bps)}")
        if clock not in ("realtime", "manual"):
            raise ConfigError(f"clock={clock!r} is not valid; use 'realtime' or 'manual'")
        if not (edge_rate_hz > 0 and math.isfinite(edge_rate_hz)):
            raise ConfigError(f"edge_rate_hz={edge_rate_hz} must be a positive number")
        self.specs = list(servos)
        self.servos = [Servo(get_model(s.model), s.dxl_id, by_bps[baud_rate_bps]) for s in servos]
        for servo in self.servos:
            if by_bps[baud_rate_bps] > (servo.model.reg("baud_rate").maximum or 7):
                raise ConfigError(f"{servo.model.name} does not support {baud_rate_bps} bps")
        joints = [s.joint_index if s.joint_index is not None else k for k, s in enumerate(servos)]
        self.physics = BusPhysics(
            self.servos, joints, world, edge_rate_hz, servos_per_joint=[s.servos for s in servos], core=physics_core
        )
        self.world = self.physics.world
        self.logic = BusLogic(self.servos, self.physics)
        self.faults = Faults(self)
        self.wire_timing = wire_timing
        self.clock = clock
        self.max_catchup_steps = max(1, int(max_catchup_s * edge_rate_hz))
        self.stats = {
            "packets": 0,
            "replies": 0,
            "ignored_wrong_baud": 0,
            "skipped_steps": 0,
            "deferred_steps": 0,
            "oversized_answers": 0,
        }
        self.answer_time_counts = [0] * (_HIST_BINS + 1)
        """Answered packets by the time from reading the instruction off the pty to writing the
        last answer (``_HIST_BIN_S`` bins; the last one: later). See :meth:`answer_time_s`."""
        self._lock = threading.RLock()
        self._port: PtyPort | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._wake_r = self._wake_w = -1
        self._handling = False
        """The serving thread is reading or handling input (manual clock: advance() waits)."""
        self._wall0 = 0.0
        self._parser = PacketParser()
        self._bus_free_at = 0.0
        self.last_error: BaseException | None = None
        """The exception that stopped the serving thread, if any."""

    # ---- lifecycle ------------------------------------------------------------------
    @property
    def port_path(self) -> str:
        if self._port is None:
            raise IgbtError("the emulator is not running; call emu.start() or use 'with Emulator(...) as emu'")
        return self._port.path

    def start(self) -> Emulator:
        """Open the pty and start serving (idempotent)."""
        if self._thread is not None:
            return self
        self._port = PtyPort()
        self._wake_r, self._wake_w = os.pipe()
        self._stop.clear()
        self._wall0 = time.monotonic() - self.physics.t_s
        self._thread = threading.Thread(target=self._serve, name="dxl-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the pty (idempotent)."""
        if self._thread is None:
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=5.0)
        self._thread = None
        for fd in (self._wake_r, self._wake_w):
            os.close(fd)
        assert self._port is not None
        self._port.close()
        self._port = None

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ---- direct access (tests, tools) -----------------------------------------------
    def _index(self, dxl_id: int) -> int:
        for k, s in enumerate(self.servos):
            if s.dxl_id == dxl_id:
                return k
        raise IgbtError(f"no servo with ID {dxl_id} on this emulated bus; IDs: {[s.dxl_id for s in self.servos]}")

    def servo(self, dxl_id: int) -> Servo:
        return self.servos[self._index(dxl_id)]

    def read_register(self, dxl_id: int, name: str) -> int:
        """A register's raw value, bypassing the wire."""
        with self._lock:
            k = self._index(dxl_id)
            self._catch_up()
            self.physics.invalidate_present()
            self.physics.publish(k)
            self.servos[k].model.reg(name)
            return self.servos[k].get(name)

    def write_register(self, dxl_id: int, name: str, value: int) -> None:
        """Set a register's raw value, bypassing the wire and its checks."""
        with self._lock:
            k = self._index(dxl_id)
            r = self.servos[k].model.reg(name)
            self.servos[k].set(name, value)
            self.physics.refresh(k, r.address, r.address + r.size)

    @contextlib.contextmanager
    def locked(self) -> Iterator[World]:
        """Hold the physics still (no step, no packet) and give the world: for consistent
        snapshots or changes from another thread, e.g. ``with emu.locked() as world: ...``."""
        with self._lock:
            yield self.world

    def set_external_torque(self, dxl_id: int, torque_n_m: float) -> None:
        """Operator/environment torque on that servo's joint, N*m."""
        with self._lock:
            self.world.external_torque_n_m[self.physics.joint[self._index(dxl_id)]] = torque_n_m

    def grip(
        self, dxl_ids: list[int], hold_q_rad, stiffness_n_m_per_rad, damping_n_m_s_per_rad, max_torque_n_m=None
    ) -> None:
        """A virtual operator's hand holds the joints of ``dxl_ids`` (see agents.sim.hand); values
        in the order of ``dxl_ids``; joints not listed are not held. All-zero gains let go."""
        hand = getattr(self.world, "hand", None)
        if hand is None:
            raise IgbtError(
                f"the world of this emulated bus ({type(self.world).__name__}) has no operator hand; "
                "use a urdf_arm or single_link world"
            )
        n = hand.n_joints

        def joint_order(values, default: float) -> np.ndarray:
            out = np.full(n, default)
            if values is None:
                return out
            values = list(values)
            if len(values) != len(dxl_ids):
                raise IgbtError(f"hand values {values!r} need one entry per ID {dxl_ids}")
            for dxl_id, v in zip(dxl_ids, values):
                out[self.physics.joint[self._index(dxl_id)]] = v
            return out

        with self._lock:
            hand.grip(
                joint_order(hold_q_rad, 0.0),
                joint_order(stiffness_n_m_per_rad, 0.0),
                joint_order(damping_n_m_s_per_rad, 0.0),
                joint_order(max_torque_n_m, np.inf),
            )

    def set_supply_voltage(self, dxl_id: int, volts: float) -> None:
        """That servo's input voltage (Present Input Voltage; outside the limits -> Input Voltage error)."""
        with self._lock:
            self.physics.set_supply_voltage(self._index(dxl_id), volts)

    def joint_position_rad(self, dxl_id: int) -> float:
        with self._lock:
            return float(self.world.q_rad[self.physics.joint[self._index(dxl_id)]])

    def advance(self, seconds: float) -> None:
        """Manual clock: run the physics for ``seconds`` (whole edge steps), after every packet
        already written to the bus has been handled (a Sync Write has no answer to wait for, so
        without this its goals would land before or after these steps at the scheduler's whim)."""
        if self.clock != "manual":
            raise IgbtError("advance() needs Emulator(..., clock='manual'); the realtime clock follows the wall clock")
        self._settle()
        with self._lock:
            for _ in range(round(seconds / self.physics.dt_s)):
                self.physics.step()

    def _settle(self, timeout_s: float = 1.0) -> None:
        """Wait until the serving thread has read and handled all input the client has written."""
        port = self._port
        if port is None or self._thread is None:
            return
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            pending, _, _ = select.select([port.master_fd], [], [], 0)
            if not pending and not self._handling:
                return
            time.sleep(0.0002)

    @property
    def time_s(self) -> float:
        return self.physics.t_s

    def latch_hardware_error(self, dxl_id: int, bit: HardwareError) -> None:
        with self._lock:
            self.physics.latch(self._index(dxl_id), bit)

    def power_cycle(self) -> None:
        """Every servo restarts: RAM to defaults, errors cleared (EEPROM kept)."""
        with self._lock:
            for k in range(len(self.servos)):
                self.logic.reboot(k)

    # ---- serving --------------------------------------------------------------------
    def _steps_due(self) -> int:
        """Whole edge steps the physics is behind the wall clock (the excess over
        ``max_catchup_steps`` is skipped and counted here)."""
        ph = self.physics
        n = int(((time.monotonic() - self._wall0) - ph.t_s) / ph.dt_s)
        if n > self.max_catchup_steps:
            skip = n - self.max_catchup_steps
            self.stats["skipped_steps"] += skip
            self._wall0 += skip * ph.dt_s
            n = self.max_catchup_steps
        return n

    def _catch_up(self, limit: int | None = None, yield_to: list[int] | None = None) -> bool:
        """Run the physics up to the wall clock: at most ``limit`` steps, and with ``yield_to``
        (file descriptors) only while none of them is readable, checked before every step (every
        call of up to ``_BATCH_STEPS`` steps for a world in C). The steps not run stay due for a
        later call. True if it stopped for input. Takes the lock per step (per call), so the side
        channel's threads get in between."""
        if self.clock != "realtime" or self._thread is None:
            return False
        ph = self.physics
        with self._lock:
            n = self._steps_due()
            if limit is not None and n > limit:
                self.stats["deferred_steps"] += n - limit
                n = limit
        chunk = _BATCH_STEPS if ph.batches else 1
        while n > 0:
            if yield_to and select.select(yield_to, [], [], 0)[0]:
                return True
            with self._lock:
                due = int(((time.monotonic() - self._wall0) - ph.t_s) / ph.dt_s)
                if due < 1:
                    return False  # another thread caught up meanwhile (read_register)
                k = min(n, chunk, due)
                if k == 1:
                    ph.step()
                else:
                    ph.advance(k)
            n -= k
        return False

    def _next_step_in_s(self, cap_s: float) -> float:
        """Seconds until the next physics step is due (0 if one is due now), at most ``cap_s``."""
        if self.clock != "realtime":
            return cap_s
        ph = self.physics
        due = self._wall0 + ph.t_s + ph.dt_s
        return min(cap_s, max(0.0, due - time.monotonic()))

    def _serve(self) -> None:
        try:
            self._serve_loop()
        except Exception as exc:  # pragma: no cover - a bug; make it visible instead of a silent bus
            self.last_error = exc
            logger.exception(
                "dxl-emulator on %s stopped: %r; the bus is silent from now on",
                self._port.path if self._port else "?",
                exc,
            )

    def _serve_loop(self) -> None:
        port = self._port
        assert port is not None
        master, wake = port.master_fd, self._wake_r
        watch = [master, wake]
        # A world in Python: wake when the next physics step is due (at least once per edge
        # period), so the physics keeps up between packets and a packet finds at most a step or
        # so due. A world in C: the steps due run in one call before each answer, so the loop
        # wakes for packets and every _IDLE_TICK_S only.
        batches = self.physics.batches
        per_step = self.clock == "realtime" and not batches
        idle_s = min(_IDLE_TICK_S, self.physics.dt_s) if per_step else _IDLE_TICK_S
        while not self._stop.is_set():
            ready, _, _ = select.select(watch, [], [], self._next_step_in_s(idle_s) if per_step else idle_s)
            self._handling = master in ready  # before the read: advance() waits for what follows
            data = port.read() if master in ready else b""
            now = time.monotonic()
            packets = self._parser.feed(data) if data else []
            if packets:
                baud = port.client_baud_bps()
                for pkt in packets:
                    replies = self.stats["replies"]
                    self._serve_packet(port, pkt, baud, now)
                    if self.stats["replies"] != replies:
                        b = int((time.monotonic() - now) / _HIST_BIN_S)
                        self.answer_time_counts[min(b, _HIST_BINS)] += 1
            self._handling = False
            # Physics after the answers, step by step, yielding to the next instruction
            # (or a stop) as soon as one is waiting: it is answered first.
            self._catch_up(yield_to=watch)

    def _serve_packet(self, port: PtyPort, pkt, baud: int | None, t_rx: float) -> None:
        if self.wire_timing and baud:
            # the instruction occupies the half-duplex bus after whatever was on it before
            self._bus_free_at = max(t_rx, self._bus_free_at) + len(pkt.raw) * 10.0 / baud
        with self._lock:
            # No physics before the answer (the steps due run after it, in the serving loop):
            # a backlog of physics, e.g. after this process was starved of CPU, never makes
            # an answer late.
            self._catch_up(limit=_PRE_REPLY_BATCH_STEPS if self.physics.batches else _PRE_REPLY_STEPS)
            self.stats["packets"] += 1
            if self.faults.unplugged:
                return
            present: dict[int, int] = {}  # ID -> servo index
            wrong_baud = False
            for k, s in enumerate(self.servos):
                if s.dxl_id in self.faults.frozen:
                    continue
                if s.baud_bps != baud:
                    wrong_baud = True
                    continue
                present.setdefault(s.dxl_id, k)
            if wrong_baud and not present:
                self.stats["ignored_wrong_baud"] += 1
            if not present:
                return
            if pkt.crc_ok:
                for k in present.values():
                    self.physics.last_comm_s[k] = self.physics.t_s
            self.physics.invalidate_present()
            outcome = self.logic.handle(pkt, present)
            frames = self._frames(outcome.replies)
            bus_bps = self.servos[next(iter(present.values()))].baud_bps
            # ID/baud changes, resets and reboots: the answers above are already built with the
            # old state, so apply them now (an observer never sees the answer before the effect)
            for fn in outcome.after:
                fn()
        self.stats["replies"] += len(frames)
        if frames:
            if self.wire_timing:
                self._bus_free_at = self._paced_write(port, frames, self._bus_free_at, bus_bps)
            else:
                port.write(b"".join(f for _, f in frames))

    @staticmethod
    def _paced_write(port: PtyPort, frames: list[tuple[float, bytes]], t: float, bps: int) -> float:
        """Write each answer when its last byte would be on a real bus (answers due
        within ``_COALESCE_S`` of each other go out together; a client sees a burst
        as one read anyway)."""
        due = []
        for delay_s, frame in frames:
            t += delay_s + len(frame) * 10.0 / bps
            due.append(t)
        i = 0
        while i < len(frames):
            j = i
            while j + 1 < len(frames) and due[j + 1] - due[i] < _COALESCE_S:
                j += 1
            _sleep_until(due[j])
            port.write(b"".join(f for _, f in frames[i : j + 1]))
            i = j + 1
        return t

    def _frames(self, replies: list[Reply]) -> list[tuple[float, bytes]]:
        """Frame the answers, applying drop/corrupt faults; ``(return delay, bytes)`` each."""
        frames: list[tuple[float, bytes]] = []
        faults = self.faults
        fast_slots: list[tuple[int, int, bytes]] = []
        fast_corrupt = False
        fast_delay = 0.0
        for r in replies:
            if faults.take_drop(r.dxl_id):
                continue
            corrupt = faults.take_corrupt(r.dxl_id)
            if r.fast:
                fast_slots.append((r.error, r.dxl_id, r.params))
                fast_corrupt |= corrupt
                fast_delay += self.servos[r.k].return_delay_s
                continue
            frame = build_status(r.dxl_id, r.error, r.params)
            if corrupt:
                frame = frame[:-1] + bytes((frame[-1] ^ 0xFF,))
            frames.append((self.servos[r.k].return_delay_s, frame))
        if fast_slots and 1 + sum(len(d) + 4 for _, _, d in fast_slots) > 0xFFFF:
            self.stats["oversized_answers"] += 1  # cannot be framed (16-bit length): a servo stays silent
            fast_slots = []
        if fast_slots:
            frame = build_fast_status(fast_slots)
            if fast_corrupt:
                frame = frame[:-1] + bytes((frame[-1] ^ 0xFF,))
            frames.append((fast_delay, frame))
        return frames

    def answer_time_s(self, q: float) -> float | None:
        """Quantile ``q`` (0..1) of the answer time in the emulator (instruction read off the pty to
        last answer written; with wire timing it includes the paced bus time), to ``_HIST_BIN_S``
        (upper bin edges; ``inf`` past 20 ms); None before any answer."""
        total = sum(self.answer_time_counts)
        if not total:
            return None
        seen = 0
        for b, n in enumerate(self.answer_time_counts):
            seen += n
            if seen >= q * total:
                return math.inf if b == _HIST_BINS else (b + 1) * _HIST_BIN_S
        return math.inf

    def answers_later_than(self, seconds: float) -> float:
        """Fraction of answers whose time in the emulator exceeded ``seconds`` (to the bin)."""
        total = sum(self.answer_time_counts)
        first = min(round(seconds / _HIST_BIN_S), _HIST_BINS)
        return sum(self.answer_time_counts[first:]) / total if total else 0.0

    # ---- in-process serving (tests, fuzzing) ------------------------------------------
    def serve_bytes(self, data: bytes, baud_bps: int | None = None) -> bytes:
        """Serve ``data`` as if it arrived on the wire at ``baud_bps`` (default: the first
        servo's baud) and return the bytes the bus answers, without the pty. Only on an
        emulator that is not started (the serving thread owns the parser); no wire timing."""
        if self._thread is not None:
            raise IgbtError("serve_bytes() is for an emulator that is not started; write to its pty instead")
        sink = _Sink()
        bps = baud_bps if baud_bps is not None else self.servos[0].baud_bps
        for pkt in self._parser.feed(data):
            self._serve_packet(sink, pkt, bps, time.monotonic())  # type: ignore[arg-type]
        return bytes(sink.data)

    @property
    def parser_pending_bytes(self) -> int:
        """Bytes the parser holds while it waits for the rest of a packet (bounded by its max_length)."""
        return self._parser.pending

    # ---- introspection ------------------------------------------------------------
    @property
    def parser_dropped_bytes(self) -> int:
        """Bytes on the wire that were not part of a packet (noise, stale partial packets)."""
        return self._parser.dropped_bytes

    def present_current_a(self) -> np.ndarray:
        """The winding current of every servo, in servo order (A)."""
        with self._lock:
            return self.physics.current_a.copy()
