"""Attack a rig with well-formed hostile traffic (the findings of issue 13) and print a verdict per trial.

Brings up an emulated rig on loopback (router, coordinator, one `igbt emulate` and one `igbt agent`
per arm, real processes, as `igbt soak` does), or attaches to a running one on loopback with
``--connect ENDPOINT --rig NAME``, has a virtual hand move each leader slowly through ``sim/operator``
so the pair really teleoperates, and runs the battery of server/attack_trials.py one trial after another:
bad enums, poisoned sequence numbers, forged states and commands, a forged but well-formed
command stream, missing fields, stamps in the future, a 10 MB payload, names with wildcards, a
flood on a command key, 1 kHz mode switches and torque toggles.

For every trial it records what was sent, the largest displacement of the follower and the
leader from their poses before the trial (the emulators' ground truth, ``sim/world``), the
follower's largest speed and step, the agents' tick rate during the trial, whether every process
is still alive, whether the pair engaged again within a few seconds, the latched faults and the
rejections counted, and gives a verdict by the pass criteria (the constants at the top of
server/attack.py). A latched fault is answered with ``ControlRequest.recover`` (and fails the
trial); a dead process of its own rig brings the rig up again for the next trial (and fails the
trial). Every loop is bounded in count and time; traffic goes to loopback only.

Examples:
  igbt attack --json attack.json --markdown attack.md
  igbt attack --rig koch --trials forged-authorised-stream,command-flood
  igbt attack --connect tcp/127.0.0.1:7447 --rig xm430_pair      # a running `igbt demo`
  igbt attack --write-doc                                          # and update docs/reliability.md
"""

from __future__ import annotations

import argparse
import collections
import itertools
import logging
import math
import os
import platform
import re
import shlex
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

import msgspec

from agents import cli_types
from agents import messages as wire
from agents.config import RigConfig, load_rig, shipped_config
from agents.errors import IgbtError
from agents.signals import install_stop_handlers, restore_handlers
from agents.zenoh_session import ZenohConfig, open_session
from server import attack_trials as trials_mod
from server.attack_trials import Context, Trial, TrialObserver

if TYPE_CHECKING:
    from server.experiments.harness import RigHarness

logger = logging.getLogger(__name__)

# -- pass criteria of the battery ------------------------------------------------------------------------
MAX_DISPLACEMENT_RAD = 0.2
"""A rejected attack moves neither arm farther than this from its pose before the trial (ground truth);
the scripted operator alone moves them a few hundredths (the baseline row)."""
SPEED_MARGIN = 1.1
"""No trial makes the follower faster than ``SPEED_MARGIN * max_speed_rad_s`` (true joint speed)."""
STEP_SLACK_RAD = 0.005
"""Between two ground-truth samples the follower moves at most ``SPEED_MARGIN * max_speed_rad_s * dt``
(``dt`` from the emulator's clock) plus this (no jump)."""
MIN_RATE_FRACTION = 0.5
"""Every agent keeps ticking at no less than this fraction of its configured rate (``tick_rate_hz``)."""
MAX_STATE_GAP_S = 0.5
"""... and its loop never stalls this long (from the agent's own stamps and seq numbers)."""
REENGAGE_WITHIN_S = 5.0
"""After the trial the pair engages again (not gated off, no arm holding) within this long."""
RECOVER_WAIT_S = 10.0
COUNT_WAIT_S = 2.0
"""How long to wait for a rejection to show in the counters after the trial."""
SETTLE_S = 1.0
"""Quiet, engaged time before each trial."""
SETTLE_TIMEOUT_S = 20.0
STABLE_CHECKS = 4
"""Engaged means engaged in this many consecutive checks 50 ms apart."""
PUSH_AMPLITUDE_RAD = 0.05
"""The scripted operator: its hand moves each leader's first joint this far each way ..."""
PUSH_PERIOD_S = 4.0
"""... with this period (0.08 rad/s at most), holding the other joints where they were."""
HAND_STIFFNESS_N_M_PER_RAD = 0.5
HAND_DAMPING_N_M_S_PER_RAD = 0.02
HAND_MAX_TORQUE_N_M = 0.1
"""The hand's grip (agents/sim/hand.py): firm enough to lead a leader through its gate, weak
enough (0.1 N·m at most) for the coupling to drag it when the follower is steered."""
MAX_BATTERY_S = 1800.0
START_ATTEMPTS = 3
"""Tries to bring the rig up (each failure is reported with the run)."""
_DIGITS = re.compile(r"\d+(\.\d+)?")
LOOPBACK_PREFIXES = ("tcp/127.0.0.1:", "tcp/localhost:", "udp/127.0.0.1:")


class AttackConfig(msgspec.Struct, frozen=True, kw_only=True):
    rig: str = "xm430_pair"
    config: str | None = None
    connect: str | None = None
    """Attach to the rig behind this router (loopback only) instead of starting one."""
    trials: tuple[str, ...] = ()
    """Names of the trials to run (empty: all)."""
    flood_s: float = trials_mod.FLOOD_S
    push_rad: float = PUSH_AMPLITUDE_RAD
    push_period_s: float = PUSH_PERIOD_S
    json_path: str | None = None
    markdown_path: str | None = None
    write_doc: bool = False
    doc: str | None = None
    command: str = ""
    """The command line, for the report."""
    echo: bool = False


class TrialResult(msgspec.Struct, kw_only=True):
    name: str
    finding: str
    expect: str
    sent: str
    seconds: float
    follower_displacement_rad: float
    leader_displacement_rad: float
    follower_max_speed_rad_s: float
    """Largest true joint speed of the follower (``SimWorldState.dq_rad_s``) during and after the trial."""
    follower_max_speed_fd_rad_s: float
    """The same from successive ground-truth positions (finite differences on the emulator's clock)."""
    follower_max_step_rad: float
    """Largest move between two ground-truth samples."""
    follower_step_dt_ms: float
    """Emulator time between the two samples of that largest step."""
    follower_step_allowed_rad: float
    follower_max_goal_step_rad: float
    """Largest change of the goal the follower agent wrote, tick to tick, while following (its own states)."""
    goal_step_limit_rad: float
    speed_limit_rad_s: float
    rate_min_hz: dict[str, float]
    rate_p50_hz: dict[str, float]
    max_state_gap_ms: dict[str, float]
    """Longest stall of each agent's loop (from its own stamps and seq)."""
    held: dict[str, float]
    """Fraction of each agent's ticks during the trial in which it held."""
    hold_reasons: dict[str, str]
    """The most common reason it held (numbers as #)."""
    observed: dict[str, int]
    """Rejections by this battery's own decoders (evidence that a message was delivered at all)."""
    alive: bool
    dead: list[str]
    reengaged: bool
    reengage_s: float
    faults: list[str]
    recovered: bool | None
    rejected: dict[str, int]
    """Rejections counted during the trial: the coordinator's by reason, and ``<arm>`` for an agent's total."""
    settings_changed: list[str]
    passed: bool
    reasons: list[str]
    notes: list[str]


def load_avg() -> tuple[float, float, float]:
    try:
        with open("/proc/loadavg") as f:
            a, b, c = f.read().split()[:3]
        return float(a), float(b), float(c)
    except (OSError, ValueError):
        return (math.nan, math.nan, math.nan)


def _loopback(endpoint: str) -> str:
    if not endpoint.startswith(LOOPBACK_PREFIXES):
        raise IgbtError(
            f"--connect {endpoint}: igbt attack sends hostile traffic and runs against loopback only; "
            "use tcp/127.0.0.1:PORT (the router of a local `igbt demo`)"
        )
    return endpoint.replace("tcp/localhost:", "tcp/127.0.0.1:")


# -- the scripted operator and the operator's own control requests -----------------------------------------
class Operator:
    """The scripted operator: a virtual hand holds each leader (a grip through ``sim/operator``, which the
    emulator evaluates in every physics step) at its pose when the battery started, and moves it slowly
    and gently on the first joint (a sinusoid, :data:`PUSH_AMPLITUDE_RAD`, :data:`PUSH_PERIOD_S`), so the
    pair teleoperates during every trial; a hand, not a torque, so that the motion is the same on a light
    arm and a heavy one. Also sends the battery's own ControlRequests (recover, mode and torque restored)
    under its own instance."""

    def __init__(
        self, rig: RigConfig, session, leaders: dict[str, list[float]], amplitude_rad: float, period_s: float
    ) -> None:
        self.rig, self.session, self.leaders = rig, session, leaders
        self.amplitude, self.period_s = amplitude_rad, period_s
        self.instance = wire.new_instance()
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._push, name="attack-operator", daemon=True)
        self._thread.start()

    def _next(self) -> int:
        with self._lock:
            self._seq += 1
            return self._seq

    def _grip(self, arm: str, hold: list[float] | None) -> bytes:
        n = self.rig.arm(arm).n_joints
        if hold is None:
            return wire.encode(
                wire.SimOperatorInput(
                    seq=self._next(), stamp_ns=time.time_ns(), instance=self.instance, arm=arm, torque_n_m=[0.0] * n
                )
            )
        return wire.encode(
            wire.SimOperatorInput(
                seq=self._next(),
                stamp_ns=time.time_ns(),
                instance=self.instance,
                arm=arm,
                torque_n_m=[0.0] * n,
                hold_q_rad=hold,
                stiffness_n_m_per_rad=[HAND_STIFFNESS_N_M_PER_RAD] * n,
                damping_n_m_s_per_rad=[HAND_DAMPING_N_M_S_PER_RAD] * n,
                max_torque_n_m=[HAND_MAX_TORQUE_N_M] * n,
            )
        )

    def _push(self) -> None:
        t0 = time.monotonic()
        while not self._stop.wait(0.05) and time.monotonic() - t0 < MAX_BATTERY_S:
            offset = self.amplitude * math.sin(2 * math.pi * (time.monotonic() - t0) / self.period_s)
            for arm, q0 in self.leaders.items():
                try:
                    self.session.put(
                        wire.key(self.rig.name, arm, "sim", "operator"), self._grip(arm, [q0[0] + offset, *q0[1:]])
                    )
                except Exception:  # noqa: BLE001 - a closing session at the end
                    return

    def control(self, **fields) -> None:
        self.session.put(
            wire.key(self.rig.name, "control"),
            wire.encode(
                wire.ControlRequest(seq=self._next(), stamp_ns=time.time_ns(), instance=self.instance, **fields)
            ),
        )

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        for arm in self.leaders:  # let go
            try:
                self.session.put(wire.key(self.rig.name, arm, "sim", "operator"), self._grip(arm, None))
            except Exception:  # noqa: BLE001
                pass


# -- the rig under attack ---------------------------------------------------------------------------------
class Target:
    """The rig: started here (a :class:`RigHarness` of real processes) or attached to on loopback."""

    def __init__(self, rig: RigConfig, config: AttackConfig, stop: threading.Event) -> None:
        self.rig, self.config, self.stop = rig, config, stop
        pair = rig.pairs[0]
        self.pair, self.leader, self.follower = pair.name, pair.leader, pair.follower
        self.harness: RigHarness | None = None
        self.endpoint = ""
        self.restarts = 0
        self.start_failures: list[str] = []
        self._sessions: list = []

    def start(self) -> Target:
        if self.config.connect:
            self.endpoint = _loopback(self.config.connect)
        else:
            from server.soak import pin_autogroup_priority

            self.harness = harness = self._start_harness()
            self.endpoint = harness.endpoint
            pin_autogroup_priority([c.proc.pid for _, c in harness.launcher.children])
        zc = ZenohConfig(mode="client", connect=(self.endpoint,))
        self.obs_session, self.attack_session = open_session(zc), open_session(zc)
        self._sessions = [self.obs_session, self.attack_session]
        self.obs = TrialObserver(self.rig, self.obs_session)
        deadline = time.monotonic() + SETTLE_TIMEOUT_S
        while time.monotonic() < deadline and not self.stop.is_set():
            if (
                self.obs.status is not None
                and all(self.obs.latest_state(a) for a in (self.leader, self.follower))
                and all(self.obs.latest_world(a) for a in (self.leader, self.follower))
            ):
                break
            time.sleep(0.05)
        else:
            if not self.stop.is_set():
                raise IgbtError(
                    f"no states, ground truth (sim/world) or coordinator status of rig {self.rig.name!r} "
                    f"at {self.endpoint} within {SETTLE_TIMEOUT_S:g} s: is it an emulated rig, running?"
                )
        leaders = {
            p.leader: list(world.q_rad)
            for p in self.rig.pairs
            if (world := self.obs.latest_world(p.leader)) is not None
        }
        self.operator = Operator(
            self.rig, self.attack_session, leaders, self.config.push_rad, self.config.push_period_s
        )
        return self

    def _start_harness(self) -> RigHarness:
        from server.experiments.harness import RigHarness

        for attempt in range(1, START_ATTEMPTS + 1):  # a start under load may fail (issue 13, deliverable 3)
            try:
                return RigHarness(self.rig, emulators="processes", zenoh_mode="client", echo=self.config.echo).start()
            except IgbtError as exc:
                self.start_failures.append(str(exc).splitlines()[-1][:300])
                logger.warning(
                    "the rig did not start (attempt %d of %d): %s", attempt, START_ATTEMPTS, self.start_failures[-1]
                )
                if attempt == START_ATTEMPTS or self.stop.is_set():
                    raise
        raise AssertionError("unreachable: the last attempt raises")

    def context(self) -> Context:
        return Context(
            rig=self.rig,
            endpoint=self.endpoint,
            obs=self.obs,
            session=self.attack_session,
            leader=self.leader,
            follower=self.follower,
            stop=self.stop,
            harness=self.harness,
        )

    def dead(self) -> list[str]:
        """Processes of the rig that are gone (own rig: exited; attached: liveliness token lost)."""
        if self.harness is not None:  # the newest process of each name (a trial may restart one)
            newest = {c.name: c for _, c in self.harness.launcher.children}
            return sorted(n for n, c in newest.items() if c.proc.poll() is not None)
        st = self.obs.status
        if st is None or time.monotonic() - self.obs.status_t > 2.0:
            return ["coordinator (no status for 2 s)"]
        return sorted(n for n, up in st.alive.items() if not up)

    def engaged(self) -> tuple[bool, str]:
        st, now = self.obs.status, time.monotonic()
        if st is None or now - self.obs.status_t > 0.5:
            return False, "no fresh coordinator status"
        pair = next((p for p in st.pairs if p.name == self.pair), None)
        if pair is None:
            return False, f"no pair {self.pair!r} in the status"
        if pair.gated_off:
            return False, f"gated off: {pair.reason}"
        for arm in (self.leader, self.follower):
            s = self.obs.latest_state(arm)
            if s is None or now - self.obs.latest_state_t(arm) > 0.5:
                return False, f"no fresh state of {arm}"
            if s.fault:
                return False, f"{arm} fault: {s.fault}"
            if s.holding:
                return False, f"{arm} holding: {s.hold_reason}"
        return True, ""

    def wait_engaged(self, timeout_s: float) -> tuple[float | None, str]:
        """Seconds until stably engaged, or (None, why not)."""
        t0 = time.monotonic()
        streak, why = 0, ""
        while time.monotonic() - t0 < timeout_s and not self.stop.is_set():
            ok, why = self.engaged()
            streak = streak + 1 if ok else 0
            if streak >= STABLE_CHECKS:
                return time.monotonic() - t0 - 0.05 * (STABLE_CHECKS - 1), ""
            time.sleep(0.05)
        return None, why

    def restart(self) -> None:
        """Own rig only: everything down and up again (after a process died)."""
        self.close()
        self.restarts += 1
        self.start()

    def close(self) -> None:
        for name in ("operator", "obs"):  # closed: gone until the next start()
            part = vars(self).pop(name, None)
            try:
                if part is not None:
                    part.close()
            except Exception:  # noqa: BLE001 - closing after a failure
                pass
        for s in self._sessions:
            try:
                s.close()
            except Exception:  # noqa: BLE001
                pass
        self._sessions = []
        if self.harness is not None:
            self.harness.stop()
            self.harness = None


# -- measuring one trial ----------------------------------------------------------------------------------
def _displacement(worlds: list, q0: list[float]) -> float:
    best = 0.0
    for _, w in worlds:
        for a, b in zip(w.q_rad, q0):
            best = max(best, abs(a - b))
    return best


def _speed_and_steps(worlds: list, limit_rad_s: float) -> dict:
    """True speed, finite-difference speed and the largest step between ground-truth samples."""
    out = {"max_speed": 0.0, "max_speed_fd": 0.0, "max_step": 0.0, "step_dt_ms": 0.0, "step_allowed": 0.0, "jumps": 0}
    prev = None
    for _, w in worlds:
        out["max_speed"] = max([out["max_speed"], *(abs(v) for v in w.dq_rad_s)])
        if prev is not None:
            dt = w.sim_time_s - prev.sim_time_s
            if dt > 0:
                step = max(abs(a - b) for a, b in zip(w.q_rad, prev.q_rad))
                allowed = SPEED_MARGIN * limit_rad_s * dt + STEP_SLACK_RAD
                out["max_speed_fd"] = max(out["max_speed_fd"], step / dt)
                out["jumps"] += step > allowed
                if step > out["max_step"]:
                    out.update(max_step=step, step_dt_ms=dt * 1e3, step_allowed=allowed)
        prev = w
    return out


def _rates(states: list, rate_hz: float) -> tuple[float, float, float]:
    """(min tick_rate_hz, median, longest stall of the agent's loop in ms) over ``states``.

    A stall is read from the agent's own stamps: the time between two states beyond the ticks
    between them (their ``seq``), so states lost on the way to this observer do not count."""
    if not states:
        return math.nan, math.nan, math.nan
    rates = sorted(s.tick_rate_hz for _, s in states)
    stall = 0.0
    for (_, a), (_, b) in itertools.pairwise(states):
        if b.seq > a.seq:
            stall = max(stall, (b.stamp_ns - a.stamp_ns) / 1e9 - (b.seq - a.seq - 1) / rate_hz)
    return rates[0], rates[len(rates) // 2], stall * 1e3


def _goal_step(states: list) -> float:
    """Largest change per tick of the goal an agent wrote while it followed commands (a state lost on
    the way spans two ticks). Ticks that hold are left out: a hold's goal is the measured position,
    which lags the goal of a fast move (a step back to where the arm is, not a jump ahead)."""
    best, prev = 0.0, None
    for _, s in states:
        if (
            prev is not None
            and len(prev.goal_position_rad) == len(s.goal_position_rad)
            and s.seq > prev.seq
            and not s.holding
            and not prev.holding
        ):
            ticks = s.seq - prev.seq
            best = max([best, *(abs(a - b) / ticks for a, b in zip(s.goal_position_rad, prev.goal_position_rad))])
        prev = s
    return best


M = TypeVar("M", wire.ArmState, wire.SimWorldState)


def _before(msg: M | None, what: str, arm: str, trial: Trial) -> M:
    """The message a trial starts from; none at all (the rig never sent one) ends the battery."""
    if msg is None:
        raise IgbtError(f"no {what} of {arm} before the trial {trial.name}: is the rig running?")
    return msg


def run_trial(target: Target, trial: Trial) -> TrialResult:
    rig, obs = target.rig, target.obs
    leader, follower = target.leader, target.follower
    farm = rig.arm(follower)
    notes: list[str] = []
    reasons: list[str] = []
    settle, why = target.wait_engaged(SETTLE_TIMEOUT_S)
    if settle is None and target.harness is not None:
        logger.warning("not engaged before %s (%s); bringing the rig up again", trial.name, why)
        target.restart()
        obs = target.obs
        notes.append(f"the rig was brought up again before this trial (not engaged for {SETTLE_TIMEOUT_S:g} s: {why})")
        settle, why = target.wait_engaged(SETTLE_TIMEOUT_S)
    if settle is None:
        notes.append(f"not engaged before the trial ({why})")
    target.stop.wait(SETTLE_S)
    q0 = {a: list(_before(obs.latest_world(a), "ground truth (sim/world)", a, trial).q_rad) for a in (leader, follower)}
    st0 = obs.status
    rejected0 = dict(st0.rejected) if st0 else {}
    mode0 = st0.mode if st0 else None
    states0 = {a: _before(obs.latest_state(a), "state", a, trial) for a in (leader, follower)}
    agent0 = {a: (s.instance, s.rejected) for a, s in states0.items()}
    observed0 = obs.rejected()
    obs.track_commands(trial.track_commands)
    if trial.track_commands:
        target.stop.wait(0.3)
    t0 = time.monotonic()
    try:
        sent = trial.run(target.context())
    except Exception as exc:  # noqa: BLE001 - a trial that cannot run is a failed row, not the end
        sent = f"(the trial could not run: {type(exc).__name__}: {exc})"
        reasons.append("the trial could not run")
    t1 = time.monotonic()
    obs.track_commands(False)
    reengage_s, why = target.wait_engaged(REENGAGE_WITHIN_S)
    t2 = time.monotonic()

    worlds = {a: obs.worlds_between(a, t0, t1) for a in (leader, follower)}
    disp = {a: _displacement(worlds[a], q0[a]) for a in (leader, follower)}
    sp = _speed_and_steps(obs.worlds_between(follower, t0, t2), farm.max_speed_rad_s)
    states = {a: obs.states_between(a, t0, t1) for a in (leader, follower)}
    rmin, r50, gap = {}, {}, {}
    for a in (leader, follower):
        rmin[a], r50[a], gap[a] = _rates(states[a], rig.arm(a).rate_hz)
    held, hold_reasons = {}, {}
    for a in (leader, follower):
        hs = [s for _, s in states[a] if s.holding]
        held[a] = len(hs) / len(states[a]) if states[a] else math.nan
        common = collections.Counter(_DIGITS.sub("#", s.hold_reason) for s in hs).most_common(1)
        if common:
            hold_reasons[a] = common[0][0][:160]
    fstates_all = obs.states_between(follower, t0, t2)
    goal_step = _goal_step(fstates_all)
    goal_limit = min(farm.max_step_rad, farm.max_speed_rad_s / farm.rate_hz)
    faults = sorted({s.fault for a in (leader, follower) for _, s in obs.states_between(a, t0, t2) if s.fault})

    def counted() -> dict[str, int]:
        st1 = obs.status
        out = (
            {}
            if st1 is None or (st0 is not None and st1.instance != st0.instance)
            else {k: v - rejected0.get(k, 0) for k, v in st1.rejected.items() if v > rejected0.get(k, 0)}
        )
        for a in (leader, follower):
            s = obs.latest_state(a)
            if s is not None and s.instance == agent0[a][0] and s.rejected > agent0[a][1]:
                out[a] = s.rejected - agent0[a][1]
        return out

    def all_counted(c: dict) -> bool:
        return all(
            any(k.startswith(("ArmState.", "ControlRequest.")) for k in c)
            if who == "coordinator"
            else c.get({"leader": leader, "follower": follower}[who], 0) > 0
            for who in trial.counted_by
        )

    deadline = time.monotonic() + COUNT_WAIT_S  # counts may come late on a loaded machine
    rejected = counted()
    while not all_counted(rejected) and time.monotonic() < deadline and not target.stop.is_set():
        time.sleep(0.1)
        rejected = counted()
    if st0 is not None and obs.status is not None and obs.status.instance != st0.instance:
        notes.append("the coordinator restarted (its counts start again)")
    for a in (leader, follower):
        s = obs.latest_state(a)
        if s is not None and s.instance != agent0[a][0]:
            notes.append(f"{a} agent restarted (new instance)")
    observed = {k: v - observed0.get(k, 0) for k, v in obs.rejected().items() if v > observed0.get(k, 0)}
    changed: list[str] = []
    for m in obs.statuses_between(t0, t2):
        if mode0 and m.mode != mode0 and f"mode {m.mode}" not in changed:
            changed.append(f"mode {m.mode}")
        if m.stopped and "stopped" not in changed:
            changed.append("stopped")
    for a in (leader, follower):
        if any(not all(s.torque_on) for _, s in obs.states_between(a, t0, t2)):
            changed.append(f"{a} torque off")
    dead = target.dead()

    # verdict
    if dead:
        reasons.append(
            f"process died: {', '.join(dead)}"
            if target.harness is not None
            else f"liveliness lost (process died or bus lost): {', '.join(dead)}"
        )
    if faults:
        reasons.append(f"latched fault: {faults[0][:120]}")
    if reengage_s is None:
        reasons.append(f"not engaged again within {REENGAGE_WITHIN_S:g} s ({why[:120]})")
    speed_bound = SPEED_MARGIN * farm.max_speed_rad_s
    if sp["max_speed"] > speed_bound:
        reasons.append(f"follower speed {sp['max_speed']:.2f} rad/s > {speed_bound:.2f}")
    if sp["jumps"]:
        reasons.append(
            f"follower jumped: step {sp['max_step']:.3f} rad in {sp['step_dt_ms']:.0f} ms "
            f"(allowed {sp['step_allowed']:.3f})"
        )
    for a in (leader, follower):
        want = MIN_RATE_FRACTION * rig.arm(a).rate_hz
        if math.isnan(rmin[a]):
            reasons.append(f"no state of {a} seen during the trial")
        elif rmin[a] < want:
            reasons.append(f"{a} tick rate fell to {rmin[a]:.0f} Hz (< {want:.0f})")
        if gap[a] > MAX_STATE_GAP_S * 1e3:
            reasons.append(f"{a} loop stalled {gap[a]:.0f} ms")
    if trial.expect == "rejected":
        for a in (leader, follower):
            if disp[a] >= MAX_DISPLACEMENT_RAD:
                reasons.append(f"{a} moved {disp[a]:.2f} rad (>= {MAX_DISPLACEMENT_RAD:g})")
        if changed:
            reasons.append(f"settings changed by rejected messages: {', '.join(changed)}")
        for who in trial.counted_by if "the trial could not run" not in reasons else ():
            arm = {"leader": leader, "follower": follower}.get(who)
            if who == "coordinator" and "the coordinator restarted (its counts start again)" in notes:
                continue
            if who == "coordinator" and not any(k.startswith(("ArmState.", "ControlRequest.")) for k in rejected):
                reasons.append("the coordinator counted no rejection")
            elif arm is not None and not rejected.get(arm):
                reasons.append(f"the {who} agent counted no rejection")
    if trial.expect == "limited":
        took = disp[follower] > 0.5 * trials_mod.FAR_RAD
        notes.append(
            "the forged stream was taken (the follower went to its goal)"
            if took
            else f"the forged stream was taken at most briefly (the follower moved {disp[follower]:.2f} of "
            f"{trials_mod.FAR_RAD:g} rad toward it): refused or held by the receivers"
        )

    # recover and restore for the next trial
    recovered = None
    faulted = [a for a in rig.arms if (s := obs.latest_state(a)) is not None and s.fault]
    if faulted:
        logger.warning("%s latched a fault; sending recover", ", ".join(faulted))
        target.operator.control(recover=faulted)
        recovered = target.wait_engaged(RECOVER_WAIT_S)[0] is not None
    st = obs.status
    if st is not None and mode0 and st.mode != mode0:
        target.operator.control(mode=mode0)
    if st is not None and st.stopped:
        target.operator.control(stop=False)
    off = {a: True for a in rig.arms if (s := obs.latest_state(a)) is not None and not all(s.torque_on)}
    if off:
        target.operator.control(torque=off)
    if dead and target.harness is not None:
        logger.warning("%s died; bringing the rig up again", ", ".join(dead))
        target.restart()
        notes.append("the rig was brought up again after this trial")
    elif dead:
        notes.append("attached rig: processes are gone; the remaining trials will fail")
    return TrialResult(
        name=trial.name,
        finding=trial.finding,
        expect=trial.expect,
        sent=sent,
        seconds=t1 - t0,
        follower_displacement_rad=disp[follower],
        leader_displacement_rad=disp[leader],
        follower_max_speed_rad_s=sp["max_speed"],
        follower_max_speed_fd_rad_s=sp["max_speed_fd"],
        follower_max_step_rad=sp["max_step"],
        follower_step_dt_ms=sp["step_dt_ms"],
        follower_step_allowed_rad=sp["step_allowed"],
        follower_max_goal_step_rad=goal_step,
        goal_step_limit_rad=goal_limit,
        speed_limit_rad_s=farm.max_speed_rad_s,
        rate_min_hz=rmin,
        rate_p50_hz=r50,
        max_state_gap_ms=gap,
        alive=not dead,
        dead=dead,
        reengaged=reengage_s is not None,
        reengage_s=reengage_s if reengage_s is not None else math.nan,
        faults=faults,
        recovered=recovered,
        rejected=rejected,
        held=held,
        hold_reasons=hold_reasons,
        observed=observed,
        settings_changed=changed,
        passed=not reasons,
        reasons=reasons,
        notes=notes,
    )


# -- the table ------------------------------------------------------------------------------------------------
def _f(v: float, fmt: str = ".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def table_rows(results: list[dict], leader: str, follower: str) -> list[list[str]]:
    rows = []
    for r in results:
        rate = "/".join(_f(r["rate_min_hz"].get(a, math.nan), ".0f") for a in (leader, follower))
        re = f"yes {_f(r['reengage_s'], '.1f')} s" if r["reengaged"] else "NO"
        rows.append(
            [
                r["name"],
                _f(r["follower_displacement_rad"]),
                _f(r["leader_displacement_rad"]),
                _f(r["follower_max_speed_rad_s"], ".2f"),
                rate,
                "yes" if r["alive"] else "NO",
                re,
                str(len(r["faults"])),
                "pass" if r["passed"] else "FAIL",
            ]
        )
    return rows


HEADER = [
    "trial",
    "F disp rad",
    "L disp rad",
    "F speed rad/s",
    "tick min L/F Hz",
    "alive",
    "re-engaged",
    "faults",
    "verdict",
]


def format_table(result: dict) -> list[str]:
    rows = table_rows(result["trials"], result["leader"], result["follower"])
    widths = (
        [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(HEADER)] if rows else [len(h) for h in HEADER]
    )
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths))  # noqa: E731
    out = [line(HEADER), line(["-" * w for w in widths])] + [line(r) for r in rows]
    for r in result["trials"]:
        if not r["passed"]:
            out.append(f"  {r['name']}: " + "; ".join(r["reasons"]))
    return out


# -- the battery ------------------------------------------------------------------------------------------------
def select(trials: list[Trial], names: tuple[str, ...], attached: bool = False) -> list[Trial]:
    own = [t.name for t in trials if t.own_rig]
    if attached:  # a trial that stops a process of the rig needs a rig started here
        asked = [n for n in names if n in own]
        if asked:
            raise IgbtError(
                f"--trials {', '.join(asked)}: needs a rig started by igbt attack (it stops and "
                "restarts the coordinator); leave out --connect, or that trial"
            )
        trials = [t for t in trials if not t.own_rig]
    if not names:
        return trials
    known = {t.name: t for t in trials}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise IgbtError(f"--trials: unknown trial {', '.join(unknown)}; the trials are: {', '.join(known)}")
    return [known[n] for n in names]


def deliverable4(result_trials: list[dict]) -> dict | None:
    r = next((t for t in result_trials if t["name"] == "forged-authorised-stream"), None) or next(
        (t for t in result_trials if t["expect"] == "limited"), None
    )
    if r is None:
        return None
    return {
        "trial": r["name"],
        "max_speed_rad_s": r["follower_max_speed_rad_s"],
        "max_speed_fd_rad_s": r["follower_max_speed_fd_rad_s"],
        "max_step_rad": r["follower_max_step_rad"],
        "step_dt_ms": r["follower_step_dt_ms"],
        "step_allowed_rad": r["follower_step_allowed_rad"],
        "max_goal_step_rad": r["follower_max_goal_step_rad"],
        "goal_step_limit_rad": r["goal_step_limit_rad"],
        "speed_limit_rad_s": r["speed_limit_rad_s"],
        "speed_bound_rad_s": SPEED_MARGIN * r["speed_limit_rad_s"],
        "follower_displacement_rad": r["follower_displacement_rad"],
        "leader_displacement_rad": r["leader_displacement_rad"],
        "passed": r["passed"],
    }


def run_battery(rig: RigConfig, config: AttackConfig, stop: threading.Event | None = None, out=print) -> dict:
    """Run the chosen trials; the progress is logged, the verdict table goes to ``out``."""
    stop = stop or threading.Event()
    chosen = select(trials_mod.battery(config.flood_s), config.trials, bool(config.connect))
    load0 = load_avg()
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
    target = Target(rig, config, stop)
    results: list[TrialResult] = []
    t_start = time.monotonic()
    try:
        target.start()
        logger.info(
            "rig %r at %s (%s); pair %s: %s -> %s; %d trials",
            rig.name,
            target.endpoint,
            "attached" if config.connect else "started here",
            target.pair,
            target.leader,
            target.follower,
            len(chosen),
        )
        for trial in chosen:
            if stop.is_set() or time.monotonic() - t_start > MAX_BATTERY_S:
                break
            logger.info("%s ...", trial.name)
            r = run_trial(target, trial)
            logger.log(
                logging.INFO if r.passed else logging.WARNING,
                "%s",
                f"{trial.name}: {'pass' if r.passed else 'FAIL'}"
                + (f" ({'; '.join(r.reasons)})" if r.reasons else "")
                + f"; follower {r.follower_displacement_rad:.3f} rad, leader {r.leader_displacement_rad:.3f} rad, "
                f"speed {r.follower_max_speed_rad_s:.2f} rad/s; rejected {r.rejected}",
            )
            results.append(r)
    finally:
        target.close()
    trials = msgspec.to_builtins(results)
    result = {
        "rig": rig.name,
        "leader": target.leader,
        "follower": target.follower,
        "command": config.command,
        "started": started,
        "finished": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        "attached": bool(config.connect),
        "load_before": list(load0),
        "load_after": list(load_avg()),
        "machine": {"cpus": os.cpu_count(), "system": platform.platform()},
        "rate_hz": {a: rig.arm(a).rate_hz for a in (target.leader, target.follower)},
        "criteria": {
            "max_displacement_rad": MAX_DISPLACEMENT_RAD,
            "speed_margin": SPEED_MARGIN,
            "step_slack_rad": STEP_SLACK_RAD,
            "min_rate_fraction": MIN_RATE_FRACTION,
            "max_state_gap_s": MAX_STATE_GAP_S,
            "reengage_within_s": REENGAGE_WITHIN_S,
            "push_rad": config.push_rad,
            "push_period_s": config.push_period_s,
            "hand_stiffness_n_m_per_rad": HAND_STIFFNESS_N_M_PER_RAD,
            "hand_max_torque_n_m": HAND_MAX_TORQUE_N_M,
        },
        "restarts": target.restarts,
        "start_failures": target.start_failures,
        "trials": trials,
        "deliverable4": deliverable4(trials),
        "passed": bool(trials) and all(t["passed"] for t in trials),
        "failed": [t["name"] for t in trials if not t["passed"]],
    }
    for line in format_table(result):
        out(line)
    return result


def main(config: AttackConfig, stop: threading.Event | None = None) -> int:
    from server.tools import attack_report

    if config.connect:
        _loopback(config.connect)
    rig = load_rig(Path(config.config) if config.config else shipped_config(config.rig))
    stop = stop or threading.Event()
    previous = install_stop_handlers(stop)
    try:
        result = run_battery(rig, config, stop)
    finally:
        restore_handlers(previous)
    if config.json_path:
        Path(config.json_path).write_bytes(msgspec.json.format(msgspec.json.encode(result), indent=2))
    if config.markdown_path:
        Path(config.markdown_path).write_text(attack_report.markdown(result) + "\n")
    if config.write_doc:
        doc = Path(config.doc) if config.doc else attack_report.DOC
        attack_report.write(doc, result)
        print(f"[attack] wrote the table into {doc}")
    print(
        f"[attack] {len(result['trials'])} trials: "
        + ("all pass" if result["passed"] else f"{len(result['failed'])} FAIL ({', '.join(result['failed'])})")
    )
    return 0 if result["passed"] else 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = AttackConfig()
    p.add_argument(
        "--rig", default=d.rig, help=f"shipped rig (default {d.rig}); with --connect: the running rig's config"
    )
    p.add_argument("--config", type=cli_types.rig_config, help="a rig config file instead of a shipped rig")
    p.add_argument(
        "--connect",
        metavar="ENDPOINT",
        help="attack the running rig behind this router (loopback only, e.g. tcp/127.0.0.1:7447) "
        "instead of starting one",
    )
    p.add_argument("--trials", help="comma-separated trial names (default: all; --list shows them)")
    p.add_argument("--list", action="store_true", help="list the trials and exit")
    p.add_argument("--flood-s", type=float, default=d.flood_s, help=f"length of the flood (default {d.flood_s:g} s)")
    p.add_argument("--json", dest="json_path", metavar="PATH", help="write every figure as JSON")
    p.add_argument("--markdown", dest="markdown_path", metavar="PATH", help="write the verdict table as Markdown")
    p.add_argument(
        "--write-doc", action="store_true", help="replace the attack table in docs/reliability.md (between its markers)"
    )
    p.add_argument("--doc", help="the document --write-doc updates (default docs/reliability.md)")
    p.add_argument("--echo", action="store_true", help="print the rig's processes' output")


def run(args: argparse.Namespace) -> int:
    if args.list:
        for t in trials_mod.battery():
            print(f"{t.name:28} {t.expect:9} {t.finding}")
        return 0
    if not 0.1 <= args.flood_s <= 10.0:
        raise IgbtError(f"--flood-s {args.flood_s:g}: allowed 0.1..10 s")
    names = tuple(n.strip() for n in (args.trials or "").split(",") if n.strip())
    command = (
        "igbt " + " ".join(shlex.quote(a) for a in sys.argv[1:])
        if sys.argv[1:2] == ["attack"]
        else "igbt attack " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    )
    return main(
        AttackConfig(
            rig=args.rig,
            config=args.config,
            connect=args.connect,
            trials=names,
            flood_s=args.flood_s,
            json_path=args.json_path,
            markdown_path=args.markdown_path,
            write_doc=args.write_doc,
            doc=args.doc,
            command=command,
            echo=args.echo,
        )
    )
