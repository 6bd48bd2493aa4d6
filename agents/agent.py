"""The agent: owns one arm's Dynamixel bus and talks Zenoh.

Each tick: one bus read, publish the state, take the latest fresh command,
shape it with the safety rules (:mod:`agents.safety`), one bus write. The
agent holds on its own whenever commands stop (deadman), on a stop request, on
a hardware error or a bus fault, and shuts down idempotently.

A hardware error or a lost bus latches a fault: the arm holds (a lost bus cannot be
commanded: the agent withdraws its liveliness token, publishes the fault and reconnects
when the bus answers again) and re-arms only on an operator's recover
(``ControlRequest.recover``): reboot the faulted motors, Goal Position = Present
Position, torque on.

Zenoh keys (docs/protocol.md): publishes ``igbt/<rig>/<arm>/state``, listens to
``igbt/<rig>/<arm>/command`` and to ``igbt/<rig>/control`` (stop / torque /
recover), declares ``igbt/<rig>/alive/<arm>``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import Counter

import msgspec
import numpy as np
import zenoh

from agents import delivery, link_report, rig_clock
from agents import messages as wire
from agents.arrival import ArrivalSignal
from agents.config import ArmConfig, RigConfig
from agents.dynamixel import hardware_errors
from agents.dynamixel.bus import DynamixelBus, JointState
from agents.dynamixel.modes import kind_of, mode_for
from agents.dynamixel.units import finite_or_zero
from agents.errors import IgbtError
from agents.rate import RateLimiter
from agents.receiver import LatestReceiver
from agents.safety import Goals, GoalShaper

logger = logging.getLogger(__name__)

RING_SAMPLES = 16
"""Samples a command or control subscriber keeps between two ticks (Zenoh drops the oldest beyond):
a flood on a key costs the agent at most this many decodes a tick, never its loop."""
LATENCY_MAX_NS = 3600 * 10**9
"""Largest ``latency_ns`` an ArmState may carry (agents/messages.py)."""
MODE_DWELL_S = 0.25
"""Least time between two operating-mode switches, and from a torque change to a torque-on:
requests alternating at 1 kHz must not turn the bus into a stream of torque-off / mode /
torque-on writes. The arm holds meanwhile; a torque-off is never delayed."""


def drain(sub, handle, limit: int = RING_SAMPLES) -> None:
    """Hand every sample waiting in ``sub`` (a ring-channel subscriber) to ``handle``, oldest first."""
    for _ in range(limit):
        sample = sub.try_recv()
        if sample is None:
            return
        handle(sample)


class CommandSlot:
    """The latest acceptable command (agents/receiver.py: decoded, for this arm, by sender instance
    and ``seq``), not older than the deadman."""

    def __init__(self, arm: str, n_joints: int, counts: Counter) -> None:
        self.counts = counts
        self.receiver = LatestReceiver(wire.ArmCommand, arm, n_joints, counts)
        self._lock = threading.Lock()

    def on_sample(self, sample: zenoh.Sample) -> None:
        msg = self.receiver.decode(sample.payload.to_bytes())
        if msg is not None:
            with self._lock:
                self.receiver.take(msg)

    def fresh(self, max_age_s: float) -> tuple[wire.ArmCommand | None, str]:
        """The latest command if it arrived within ``max_age_s`` and is not older than that by its stamp."""
        with self._lock:
            msg, t_rx = self.receiver.msg, self.receiver.t_rx
            conflict = self.receiver.conflict(time.monotonic())
        if msg is None:
            return None, "no command received yet"
        if conflict:
            return None, f"commands: {conflict}"
        age_rx = time.monotonic() - t_rx
        if age_rx > max_age_s:
            return None, f"deadman: no command for {age_rx * 1e3:.0f} ms"
        source = msg.source_stamp_ns if msg.source_stamp_ns > 0 else msg.stamp_ns
        # Rig time (agents/rig_clock.py) on both sides: the machines' wall clocks do not matter.
        age_sent = (rig_clock.now_ns() - min(msg.stamp_ns, source)) / 1e9
        if age_sent > max_age_s:  # sent long ago, or computed from an old state: never act on it
            self.counts["ArmCommand.late"] += 1
            return None, f"commands arrive {age_sent * 1e3:.0f} ms after they were sent; {_clock_hint()}"
        return msg, ""


def _clock_hint() -> str:
    """What to check when commands look late, by what the rig clock knows."""
    clock = rig_clock.CLOCK
    if not clock.synced:
        return "no estimate of the coordinator's clock yet (does it answer igbt/<rig>/clock?)"
    return f"check the link (rig clock within {clock.error_ns / 1e6:.1f} ms of the coordinator's)"


class Agent:
    """One arm's process logic; :meth:`run` loops until ``stop`` is set."""

    def __init__(self, rig: RigConfig, arm_name: str, session: zenoh.Session, bus: DynamixelBus) -> None:
        self.rig = rig
        self.name = arm_name
        self.arm: ArmConfig = rig.arm(arm_name)
        self.session = session
        self._sample_link_at_s, self._sample_link_now = -math.inf, ""
        self.bus = bus
        self.n = self.arm.n_joints
        # Joints whose motor cannot measure or limit current (ALOHA's XL430 leader gripper) run
        # position mode with Goal PWM as the gate; their current is estimated from Present Load.
        self.measures_current = np.array([m.measures_current for m in bus.models], dtype=bool)
        self.stall_a = np.array([m.stall_current_a for m in bus.models], dtype=float) * bus.units.servos
        self._all_sense_current = bool(self.measures_current.all())  # asked every tick: a bool, not an array
        self._any_sense_current = bool(self.measures_current.any())
        self._bus_modes: dict[str, list[int]] = {}
        self.counts: Counter = Counter()
        self.slot = CommandSlot(arm_name, self.n, self.counts)
        self.shaper: GoalShaper | None = None
        self.seq = 0
        self.stopped = False
        self.fault = ""
        self.hw_error = np.zeros(self.n, dtype=np.int64)
        self.latency_ns = -1
        self.last_goals: Goals | None = None
        self.rate: RateLimiter | None = None
        self._closed = False
        self._lock = threading.Lock()
        self._pending_torque: bool | None = None
        self._recover = False
        self._last_q = np.zeros(self.n)
        self.instance = wire.new_instance()
        self._last_mode_switch = -np.inf
        self._last_torque_change = -np.inf
        self._pub = delivery.sample_publisher(session, wire.key(rig.name, arm_name, "state"))
        # Ring channels, drained once a tick: a flood on either key is dropped by Zenoh, not decoded here.
        self._command_sub = session.declare_subscriber(
            wire.key(rig.name, arm_name, "command"), zenoh.handlers.RingChannel(RING_SAMPLES)
        )
        self._control_sub = session.declare_subscriber(
            wire.key(rig.name, "control"), zenoh.handlers.RingChannel(RING_SAMPLES)
        )
        self._subs = [self._command_sub, self._control_sub]
        # A leader ticks on its commands (each comes from a follower state): it writes the gate the
        # moment it is computed, phase-locked to its follower, instead of up to a period later.
        self.tick_on_command = self.arm.tick == "command" or (self.arm.tick == "auto" and self.arm.role == "leader")
        self._arrival = ArrivalSignal(self._command_sub, arm_name) if self.tick_on_command else None
        self._token: zenoh.LivelinessToken | None = session.liveliness().declare_token(
            wire.key(rig.name, "alive", arm_name)
        )
        self._control = wire.WireDecoder(wire.ControlRequest, None, self.counts)

    # -- control requests ----------------------------------------------------------
    def poll_inputs(self) -> None:
        """Take the commands and control requests that arrived since the last tick."""
        drain(self._control_sub, self._on_control)
        if self._arrival is None:
            drain(self._command_sub, self.slot.on_sample)
            return
        first = self._arrival.kept()  # arrived before those in the ring: taken first
        if first is not None:
            self.slot.on_sample(first)
        drain(self._command_sub, self.slot.on_sample)
        self._arrival.rearm()

    def _on_control(self, sample: zenoh.Sample) -> None:
        msg = self._control.try_decode(sample.payload.to_bytes())
        if msg is None:
            return
        with self._lock:
            if msg.stop is not None:
                self.stopped = msg.stop
            if msg.torque is not None and self.name in msg.torque:
                self._pending_torque = msg.torque[self.name]
            if msg.recover is not None and self.name in msg.recover:
                self._recover = True

    # -- start-up ------------------------------------------------------------------------
    def bus_modes(self, servo: wire.ServoIntent) -> list[int]:
        """Per joint, the Operating Mode that realises the servo intent on that joint's motor
        (asked every tick: computed once per intent)."""
        modes = self._bus_modes.get(servo)
        if modes is None:
            modes = self._bus_modes[servo] = [int(mode_for(servo, bool(c))) for c in self.measures_current]
        return modes

    def current_limit_a(self) -> np.ndarray:
        """Full current limit per joint; for PWM-gated joints the current-equivalent of the PWM limit."""
        return np.where(
            self.measures_current, np.nan_to_num(self.bus.current_limit_a), self.stall_a * self.bus.pwm_limit_frac
        )

    def arm_motors(self) -> None:
        """Put every joint into current-based position and torque on (Goal = Present first)."""
        self.bus.set_operating_mode(self.bus_modes("position"))  # torque off, mode, Goal = Present, torque on
        self.shaper = GoalShaper(self.arm, self.current_limit_a())
        js = self.bus.read()
        goals = self.shaper.hold(js.q_rad, "starting")
        self._write(goals)
        self.last_goals = goals

    def _armed(self) -> GoalShaper:
        """The goal shaper, made by :meth:`arm_motors`."""
        if self.shaper is None:
            raise RuntimeError(f"arm {self.name!r} is not armed yet; call arm_motors() first")
        return self.shaper

    def _write(self, goals: Goals) -> None:
        """One bus write of the goals; PWM-gated joints get their gate as a PWM fraction."""
        i = goals.goal_current_a
        if self._all_sense_current:
            self.bus.write(q_rad=goals.goal_position_rad, current_a=i)
            return
        pwm = np.where(self.measures_current, np.nan, i / self.stall_a)
        cur = np.where(self.measures_current, i, np.nan) if self._any_sense_current else None
        self.bus.write(q_rad=goals.goal_position_rad, current_a=cur, pwm_frac=pwm)

    # -- the loop ---------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Tick until ``stop``. A lost bus latches a fault and waits (see :meth:`wait_for_recovery`)."""
        self.rate = RateLimiter(self.arm.rate_hz, warn=logger.warning)
        if self.shaper is None:
            self.arm_motors()
        while not stop.is_set():
            try:
                self.tick()
            except IgbtError as exc:
                self._enter_fault(f"{type(exc).__name__}: {exc}")
                if not self.wait_for_recovery(stop):
                    return
                continue
            except Exception as exc:
                self.counts["Agent.internal_error"] += 1
                if not self.fault:
                    logger.error("internal error, holding until an operator's recover: %s: %s", type(exc).__name__, exc)
                    logger.debug("the internal error's traceback", exc_info=True)
                    self.fault = f"internal error: {type(exc).__name__}: {exc}"
                self._hold_after_error()
            if self.fault and self._take_recover():
                self.recover_hardware()
            self.rate.sleep(self._arrival.event if self._arrival is not None else None)

    def _hold_after_error(self) -> None:
        """After an unexpected error in a tick: write this arm's safe hold and say so, if the bus lets us."""
        try:
            js = self.bus.read()
            self.last_goals = self._armed().hold(js.q_rad, self.fault)
            self._write(self.last_goals)
            self.publish(js, rig_clock.now_ns())
        except Exception:  # noqa: BLE001 - the fault is latched already; the next tick tries again
            pass

    def _take_recover(self) -> bool:
        with self._lock:
            want, self._recover = self._recover, False
        return want

    def recover_hardware(self) -> None:
        """An operator's recover after a hardware error: reboot those motors, Goal = Present, torque on."""
        bad = [self.arm.joint_names[k] for k in np.flatnonzero(self.hw_error)]
        try:
            if bad:
                self.bus.reboot(bad)  # clears the latched error; the motors come back torque off
                self.bus.enable_torque(bad)  # Goal Position = Present Position first
            self.hw_error = self.bus.hardware_error_status().astype(np.int64)
        except IgbtError as exc:
            logger.error("recover failed: %s", exc)
            return
        if self.hw_error.any():
            logger.error(
                "recover: the hardware error is still there on %s; fix its cause first",
                [self.arm.joint_names[k] for k in np.flatnonzero(self.hw_error)],
            )
            return
        logger.info("recovered from: %s (rebooted %s)", self.fault, ", ".join(bad) or "nothing")
        self.fault = ""

    def wait_for_recovery(self, stop: threading.Event) -> bool:
        """The bus is lost: withdraw the liveliness token, publish the fault, reconnect when it answers
        and re-arm only on an operator's recover. True once running again; False on ``stop``."""
        reason = self.fault
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        try:
            self.bus.close(torque_off=False)  # cannot reach the motors; they keep their last goals
        except IgbtError:
            pass
        self._take_recover()  # a recover sent before the fault does not count
        # Reconnect at the configured baud only: a late answer while probing others can pass for a
        # motor at another rate.
        self.bus.config = msgspec.structs.replace(self.bus.config, probe_other_baud_rates=False)
        back_since = None
        while not stop.wait(0.2):
            self.poll_inputs()
            if back_since is None:
                try:
                    self.bus.connect()
                    back_since = time.monotonic()
                    self.fault = f"{reason} (the bus answers again: send recover to re-arm)"
                    logger.info("the bus on %s answers again; waiting for an operator's recover", self.bus.port)
                except IgbtError:
                    self._publish_fault()
                    continue
            try:
                js = self.bus.read()
                self.hw_error = self.bus.hardware_error_status().astype(np.int64)
            except IgbtError:
                back_since = None
                self.fault = reason
                try:
                    self.bus.close(torque_off=False)
                except IgbtError:
                    pass
                continue
            try:  # the motors still run their last goals: hold (follower) / close the gate (leader)
                self.last_goals = self._armed().hold(js.q_rad, self.fault)
                self._write(self.last_goals)
            except IgbtError:
                continue
            self.publish(js, rig_clock.now_ns())
            if self._take_recover():
                try:
                    if self.hw_error.any():
                        self.bus.reboot([self.arm.joint_names[k] for k in np.flatnonzero(self.hw_error)])
                        self.hw_error[:] = 0
                    self.arm_motors()  # mode, Goal Position = Present Position, torque on, hold
                except IgbtError as exc:
                    logger.error("recover failed: %s", exc)
                    continue
                self.fault = ""
                self._token = self.session.liveliness().declare_token(wire.key(self.rig.name, "alive", self.name))
                logger.info("recovered after: %s", reason)
                return True
        return False

    def tick(self) -> None:
        self.poll_inputs()
        js = self.bus.read()
        self._last_q = js.q_rad
        read_ns = rig_clock.now_ns()
        if js.alert.any():
            self._check_hardware(js)
        self.publish(js, read_ns)
        self._apply_torque_request()
        with self._lock:
            stopped = self.stopped
        cmd, why = self.slot.fresh(self.arm.deadman_ms / 1e3)
        if self.fault:
            goals = self._armed().hold(js.q_rad, self.fault)
        elif stopped:
            goals = self._armed().hold(js.q_rad, "stop button")
        elif not self.bus.torque_enabled.all():
            goals = self._armed().hold(js.q_rad, "torque is off")
        else:
            goals = self._shape(js, cmd, why)
        if not goals.holding and self.bus_modes(goals.servo) != self.bus.operating_modes:  # IntEnum == int
            if time.monotonic() - self._last_mode_switch < MODE_DWELL_S:
                self.counts["ArmCommand.mode_switch_too_soon"] += 1
                goals = self._armed().hold(
                    js.q_rad, f"operating mode switches are {MODE_DWELL_S * 1e3:.0f} ms apart at least"
                )
            else:
                self._switch_mode(goals.servo, js)
                self._last_mode_switch = time.monotonic()
        self._write(goals)
        if cmd is not None and not goals.holding and cmd.source_stamp_ns > 0:
            self.latency_ns = min(max(0, rig_clock.now_ns() - cmd.source_stamp_ns), LATENCY_MAX_NS)
        self.last_goals = goals

    def _shape(self, js: JointState, cmd: wire.ArmCommand | None, why: str) -> Goals:
        """The shaper's goals; a command it cannot use (whatever made it fail) holds the arm instead."""
        try:
            return self._armed().shape(js.q_rad, cmd, why_not=why)
        except Exception as exc:  # noqa: BLE001 - no decoded message may take the agent down
            self.counts["ArmCommand.unusable"] += 1
            return self._armed().hold(
                js.q_rad, f"command {getattr(cmd, 'seq', '?')} not usable ({type(exc).__name__}: {exc})"
            )

    def _switch_mode(self, servo: wire.ServoIntent, js: JointState) -> None:
        """Safe mode change (FRBT's leader is a current servo): torque off, mode, Goal = Present, torque on."""
        self.bus.set_operating_mode(self.bus_modes(servo))  # zeroes Goal Current / Goal PWM first

    def _apply_torque_request(self) -> None:
        """The latest torque request: off at once; on only :data:`MODE_DWELL_S` after the last change
        (a flood of toggles costs the bus two writes per dwell, not one per tick). Already so: nothing."""
        now = time.monotonic()
        with self._lock:
            want = self._pending_torque
            if want is None or (want and now - self._last_torque_change < MODE_DWELL_S):
                return  # an early torque-on stays pending until the dwell has passed
            self._pending_torque = None
        enabled = self.bus.torque_enabled
        if want and not enabled.all():
            self.bus.enable_torque()  # Goal Position = Present Position before each torque on
        elif not want and enabled.any():
            self.bus.disable_torque()
        else:
            return
        self._last_torque_change = now

    def _check_hardware(self, js: JointState) -> None:
        self.hw_error = self.bus.hardware_error_status().astype(np.int64)
        if self.hw_error.any() and not self.fault:
            self.fault = "; ".join(
                hardware_errors.describe(self.arm.joint_names[k], self.arm.bus.joints[k].dxl_id, int(self.hw_error[k]))
                for k in np.flatnonzero(self.hw_error)
            )

    def publish(self, js: JointState, read_ns: int) -> None:
        goals = self.last_goals
        # A fault found in this read holds the arm from this tick on (tick() holds whenever
        # self.fault is set): say so now, not one tick late with the last tick's goals.
        if goals is not None and goals.holding:
            holding, reason = True, goals.reason
        elif self.fault:
            holding, reason = True, self.fault
        else:
            holding, reason = goals is None, "starting" if goals is None else ""
        current = finite_or_zero(js.current_a)
        if not self._all_sense_current:  # Present Load -> current where it is not measured
            current = np.where(self.measures_current, current, finite_or_zero(js.load_percent) / 100.0 * self.stall_a)
        msg = wire.ArmState(
            seq=self.seq,
            stamp_ns=read_ns,
            instance=self.instance,
            arm=self.name,
            q_rad=js.q_rad.tolist(),
            dq_rad_s=js.dq_rad_s.tolist(),
            current_a=current.tolist(),
            hardware_error=self.hw_error.tolist(),
            servo=[kind_of(m) for m in self.bus.operating_modes],
            torque_on=self.bus.torque_enabled.tolist(),
            goal_position_rad=(goals.goal_position_rad if goals else js.q_rad).tolist(),
            goal_current_a=(goals.goal_current_a if goals else np.zeros(self.n)).tolist(),
            command_seq=goals.command_seq if goals else -1,
            holding=holding,
            hold_reason=reason,
            fault=self.fault,
            bus_errors=self._bus_errors(),
            tick_rate_hz=self.rate.achieved_hz if self.rate else 0.0,
            latency_ns=self.latency_ns,
            rejected=sum(self.counts.values()),
            clock_offset_ns=rig_clock.CLOCK.wall_offset_ns(),
            clock_rtt_ns=rig_clock.CLOCK.rtt_ns,
            sample_link=self._sample_link(),
        )
        self.seq += 1
        self._pub.put(wire.encode(msg))

    def _sample_link(self) -> str:
        """The protocol the samples travel on, read from the session's live links once a second."""
        now = time.monotonic()
        if now - self._sample_link_at_s >= 1.0:
            self._sample_link_at_s = now
            self._sample_link_now = link_report.paths(self.session)[0]
        return self._sample_link_now

    def _bus_errors(self) -> int:
        try:
            s = self.bus.stats()
        except IgbtError:
            return 0
        return s.timeouts + s.corrupt + s.other_errors

    def _enter_fault(self, reason: str) -> None:
        self.fault = reason
        logger.error("FAULT: %s", reason)
        self._publish_fault()

    def _publish_fault(self) -> None:
        """A state that says "faulted" with the last positions read (nothing new can be measured)."""
        q = self._last_q.tolist()
        msg = wire.ArmState(
            seq=self.seq,
            stamp_ns=rig_clock.now_ns(),
            instance=self.instance,
            arm=self.name,
            q_rad=q,
            dq_rad_s=[0.0] * self.n,
            current_a=[0.0] * self.n,
            hardware_error=self.hw_error.tolist(),
            servo=[kind_of(m) for m in self.bus.operating_modes],
            torque_on=[False] * self.n,
            goal_position_rad=q,
            goal_current_a=[0.0] * self.n,
            holding=True,
            hold_reason="fault",
            fault=self.fault,
            clock_offset_ns=rig_clock.CLOCK.wall_offset_ns(),
            clock_rtt_ns=rig_clock.CLOCK.rtt_ns,
        )
        self.seq += 1
        self._pub.put(wire.encode(msg))

    # -- shutdown ------------------------------------------------------------------------------
    def shutdown(self) -> str:
        """Leave the arm safe per ``on_exit``, close the bus, undeclare; idempotent. Returns what it did."""
        if self._closed:
            return "already shut down"
        self._closed = True
        what = []
        try:
            if self.bus.connected and self.arm.role == "follower" and self.arm.on_exit == "park":
                self._park()
                what.append("parked")
            if self.bus.connected:
                if self.arm.role == "follower" and self.arm.on_exit == "hold":
                    js = self.bus.read()
                    self.bus.write(q_rad=js.q_rad)
                    self.bus.close(torque_off=False)
                    what.append("holding its present position with torque on")
                else:
                    self.bus.close(torque_off=True)
                    what.append("torque off")
        except IgbtError as exc:
            what.append(f"could not reach the bus at shutdown ({exc}); the servos keep their last goals")
            try:
                self.bus.close(torque_off=False)
            except IgbtError:
                pass
        if self._arrival is not None:
            self._arrival.close()
        for sub in self._subs:
            sub.undeclare()
        if self._token is not None:
            self._token.undeclare()
        self._pub.undeclare()
        summary = "shut down: " + ", ".join(what)
        logger.info("%s", summary)
        return summary

    def _park(self) -> None:
        target = np.asarray(self.arm.park_q_rad, dtype=float)
        rate = RateLimiter(self.arm.rate_hz)
        deadline = time.monotonic() + self.arm.park_time_s
        step = self.arm.ramp_speed_rad_s / self.arm.rate_hz
        goal = self.bus.read().q_rad
        while time.monotonic() < deadline and np.max(np.abs(goal - target)) > 1e-3:
            goal = goal + np.clip(target - goal, -step, step)
            self.bus.write(q_rad=goal, current_a=self.bus.current_limit_a)
            rate.sleep()
