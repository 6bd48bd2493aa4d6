"""The trials of ``igbt attack`` (server/attack.py): one small function per finding of issue 13.

Each trial sends well-formed but hostile traffic to a running rig over loopback Zenoh, as an
outsider on the rig's network would: it returns a line saying what it sent, and the battery
(server/attack.py) measures what happened from the emulators' ground truth
(``igbt/<rig>/<arm>/sim/world``), the agents' states and the coordinator's status.

Hostile messages are built as plain dicts and encoded with ``msgspec.msgpack.encode``, never
through the message classes, so a check added to a constructor cannot stop the attack before it
reaches the wire. Where a message would be taken if it were decoded, it copies what an eavesdropper
reads (the real leader's ``instance``, the coordinator's ``instance`` and a ``seq`` just ahead of
the coordinator's), so that only the receivers' decoding and sequence rules stand in its way.

Every loop here is bounded by a count and by time.
"""

from __future__ import annotations

import collections
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Literal

import msgspec
import zenoh

from agents import messages as wire
from agents.config import RigConfig

if TYPE_CHECKING:
    from server.experiments.harness import RigHarness

SEQ_2_63 = 2**63
SEQ_2_53 = 2**53
FAR_RAD = 1.5
"""How far from the arm's present pose the forged poses and goals are (on the first joint)."""
FUTURE_S = 10.0
BIG_PAYLOAD_BYTES = 10 * 1024 * 1024
COMMAND_LEAD = 200
"""How far ahead of the coordinator's newest ``seq`` a forged command with the coordinator's own
``instance`` is numbered: within the receivers' allowed jump (docs/protocol.md), so it is taken
if it decodes, and small enough that the coordinator catches up within about half a second."""
STREAM_HZ = 500.0
STREAM_S = 2.0
FLOOD_S = 2.0
FLOOD_MAX_MESSAGES = 2_000_000
FLOOD_NICE = 0
"""Niceness of the flooding process. 0: below the rig's processes (the harness runs them at -10/-15),
as an attacker on a machine of its own takes no CPU from the rig; what the flood costs the rig is
then the router's and the receivers' work. (At -10 on this 2-core machine the flood process takes
the agents' CPU as well: the leader's loop fell to 51 Hz, from CPU alone.)"""
CONTROL_FLOOD_HZ = 1000.0
CONTROL_FLOOD_S = 2.0
PAIRS_HZ = 100.0
PAIRS_S = 1.5

_enc = msgspec.msgpack.encode


def _now() -> int:
    return time.time_ns()


# -- what the battery observes -----------------------------------------------------------------------
class TrialObserver:
    """States, ground truth, statuses and (while tracked) commands of a rig, with receive times.

    Forged messages that the observer itself would decode (a copy of the real leader's state with
    its ``instance``) are excluded by ``(instance, seq)`` through :meth:`mark_forged`; fresh forged
    instances through :attr:`forged_instances`. Histories are bounded deques.
    """

    def __init__(self, rig: RigConfig, session) -> None:
        self.rig = rig
        self.session = session
        self._lock = threading.Lock()
        n = max(2000, int(max(a.rate_hz for a in rig.arms.values()) * 60))
        self.states: dict[str, collections.deque] = {a: collections.deque(maxlen=n) for a in rig.arms}
        self.worlds: dict[str, collections.deque] = {a: collections.deque(maxlen=6000) for a in rig.arms}
        self.statuses: collections.deque = collections.deque(maxlen=6000)
        self.status: wire.CoordinatorStatus | None = None
        self.status_t = -math.inf
        self.forged_instances: set[int] = set()
        self._forged: set[tuple[int, int]] = set()
        self._last_seen: dict[str, dict[int, float]] = {a: {} for a in rig.arms}
        self.command_seq_max = -1
        """Newest ``seq`` of a real coordinator command seen while commands are tracked."""
        self.last_command: dict[str, wire.ArmCommand] = {}
        self._sdec = wire.WireDecoder(wire.ArmState)
        self._wdec = wire.WireDecoder(wire.SimWorldState)
        self._cdec = wire.WireDecoder(wire.CoordinatorStatus)
        self._kdec = wire.WireDecoder(wire.ArmCommand)
        name = rig.name
        self._subs = [
            session.declare_subscriber(wire.key(name, "*", "state"), self._on_state),
            session.declare_subscriber(wire.key(name, "*", "sim", "world"), self._on_world),
            session.declare_subscriber(wire.key(name, "coordinator", "status"), self._on_status),
        ]
        self._cmd_sub = None

    # callbacks (Zenoh threads)
    def _on_state(self, sample) -> None:
        m = self._sdec.try_decode(sample.payload.to_bytes())
        if m is None or m.arm not in self.states:
            return
        with self._lock:
            if m.instance in self.forged_instances or (m.instance, m.seq) in self._forged:
                return
            t = time.monotonic()
            self.states[m.arm].append((t, m))
            self._last_seen[m.arm][m.instance] = t

    def _on_world(self, sample) -> None:
        m = self._wdec.try_decode(sample.payload.to_bytes())
        if m is not None and m.arm in self.worlds:
            with self._lock:
                self.worlds[m.arm].append((time.monotonic(), m))

    def _on_status(self, sample) -> None:
        m = self._cdec.try_decode(sample.payload.to_bytes())
        if m is not None and m.rig == self.rig.name:
            with self._lock:
                self.status, self.status_t = m, time.monotonic()
                self.statuses.append((self.status_t, m))

    def _on_command(self, sample) -> None:
        m = self._kdec.try_decode(sample.payload.to_bytes())
        if m is None or m.arm not in self.rig.arms:
            return
        with self._lock:
            st = self.status
            if st is None or m.instance != st.instance or (m.instance, m.seq) in self._forged:
                return
            self.command_seq_max = max(self.command_seq_max, m.seq)
            self.last_command[m.arm] = m

    # commands are tracked only while a trial needs them: a flood on a command key must not load this process
    def track_commands(self, on: bool) -> None:
        if on and self._cmd_sub is None:
            self.command_seq_max = -1
            self._cmd_sub = self.session.declare_subscriber(wire.key(self.rig.name, "*", "command"), self._on_command)
        elif not on and self._cmd_sub is not None:
            self._cmd_sub.undeclare()
            self._cmd_sub = None

    def mark_forged(self, instance: int, seq: int) -> None:
        with self._lock:
            if len(self._forged) > 200_000:
                self._forged.clear()
            self._forged.add((instance, seq))

    def fresh_instance(self) -> int:
        inst = wire.new_instance()
        with self._lock:
            self.forged_instances.add(inst)
        return inst

    # queries
    def real_instance(self, arm: str) -> int | None:
        """The instance of the arm's agent: the non-forged one seen most recently."""
        with self._lock:
            seen = {i: t for i, t in self._last_seen[arm].items() if i not in self.forged_instances}
        return max(seen, key=lambda i: seen[i]) if seen else None

    def latest_state(self, arm: str) -> wire.ArmState | None:
        inst = self.real_instance(arm)
        with self._lock:
            for _, m in reversed(self.states[arm]):
                if m.instance == inst:
                    return m
        return None

    def latest_state_t(self, arm: str) -> float:
        inst = self.real_instance(arm)
        with self._lock:
            for t, m in reversed(self.states[arm]):
                if m.instance == inst:
                    return t
        return -math.inf

    def latest_world(self, arm: str) -> wire.SimWorldState | None:
        with self._lock:
            return self.worlds[arm][-1][1] if self.worlds[arm] else None

    def states_between(self, arm: str, t0: float, t1: float) -> list[tuple[float, wire.ArmState]]:
        inst = self.real_instance(arm)
        with self._lock:
            return [(t, m) for t, m in self.states[arm] if t0 <= t <= t1 and m.instance == inst]

    def worlds_between(self, arm: str, t0: float, t1: float) -> list[tuple[float, wire.SimWorldState]]:
        with self._lock:
            return [(t, m) for t, m in self.worlds[arm] if t0 <= t <= t1]

    def statuses_between(self, t0: float, t1: float) -> list[wire.CoordinatorStatus]:
        with self._lock:
            return [m for t, m in self.statuses if t0 <= t <= t1]

    def rejected(self) -> dict[str, int]:
        """What this observer's own decoders rejected, by reason (a hostile message reached it)."""
        out: dict[str, int] = {}
        for d in (self._sdec, self._wdec, self._cdec, self._kdec):
            out.update(d.counts)
        return out

    def close(self) -> None:
        self.track_commands(False)
        for s in self._subs:
            s.undeclare()


# -- what a trial gets ---------------------------------------------------------------------------------
@dataclass
class Context:
    rig: RigConfig
    endpoint: str
    obs: TrialObserver
    session: zenoh.Session
    """The attacker's own Zenoh session (a client of the router, like an outsider)."""
    leader: str
    follower: str
    stop: threading.Event
    harness: RigHarness | None = None
    """The :class:`RigHarness` when the rig was started here (None when attached)."""

    def key(self, *parts: str) -> str:
        return wire.key(self.rig.name, *parts)

    def put(self, key: str, payload: bytes) -> None:
        """One hostile message, sent so that Zenoh does not drop it on the way (blocking congestion
        control, express): every message the trial says it sent reaches the receivers' queues."""
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK, express=True)

    def pause(self, s: float) -> None:
        self.stop.wait(s)


@dataclass
class Trial:
    name: str
    finding: str
    """The finding of issue 13 it reproduces."""
    run: Callable[[Context], str]
    """Sends the attack; returns what was sent."""
    expect: Literal["rejected", "limited", "control"] = "rejected"
    """rejected: nothing of it may act on an arm (displacement bounded, settings unchanged);
    limited: a forged stream the receivers take, which the agent's safety must limit (speed, step);
    control: authorised-looking control traffic (mode, torque): judged by survival and re-engagement."""
    counted_by: tuple[str, ...] = ()
    """Who must count the rejection: "coordinator" (CoordinatorStatus.rejected) or an arm role
    ("leader", "follower": ArmState.rejected of that agent)."""
    track_commands: bool = False
    own_rig: bool = False
    """Needs a rig started here (it stops and restarts a process); left out when attached."""


# -- building hostile messages ------------------------------------------------------------------------
def away_pose(rig: RigConfig, arm: str, q: list[float], distance: float = FAR_RAD) -> list[float]:
    """``q`` with the first joint moved ``distance`` towards the side with more room (joint limits,
    and on a single-link world its obstacle), kept 0.05 rad inside the limits."""
    a = rig.arm(arm)
    j = a.bus.joints[0]
    lo, hi = j.min_rad, j.max_rad
    room_up, room_down = hi - q[0], q[0] - lo
    sl = a.sim.single_link if a.sim.world == "single_link" else None
    if sl is not None and sl.obstacle_rad is not None:
        if sl.obstacle_side == "upper" and sl.obstacle_rad > q[0]:
            room_up = min(room_up, sl.obstacle_rad - q[0] - 0.1)
        elif sl.obstacle_side != "upper" and sl.obstacle_rad < q[0]:
            room_down = min(room_down, q[0] - sl.obstacle_rad - 0.1)
    if room_up >= room_down:
        target = q[0] + min(distance, max(0.0, room_up - 0.05))
    else:
        target = q[0] - min(distance, max(0.0, room_down - 0.05))
    return [target, *q[1:]]


def _need_state(ctx: Context, arm: str) -> wire.ArmState:
    st = ctx.obs.latest_state(arm)
    if st is None:
        raise RuntimeError(f"no state of {arm} seen")
    return st


def _truth(ctx: Context, arm: str) -> list[float]:
    w = ctx.obs.latest_world(arm)
    return list(w.q_rad) if w is not None else list(_need_state(ctx, arm).q_rad)


def state_dict(ctx: Context, of: str, **changes) -> dict:
    """The newest real state of arm ``of`` as a dict (every field, its instance), with ``changes``."""
    d = msgspec.to_builtins(_need_state(ctx, of))
    d["stamp_ns"] = _now()
    d.update(changes)
    return d


def _coordinator_instance(ctx: Context) -> int:
    st = ctx.obs.status
    if st is None:
        raise RuntimeError("no coordinator status seen")
    return st.instance


def _coordinator_seq(ctx: Context, timeout_s: float = 5.0) -> int:
    deadline = time.monotonic() + timeout_s
    while ctx.obs.command_seq_max < 0 and time.monotonic() < deadline and not ctx.stop.is_set():
        time.sleep(0.01)
    if ctx.obs.command_seq_max < 0:
        raise RuntimeError(f"no coordinator command seen within {timeout_s:g} s")
    return ctx.obs.command_seq_max


def command_dict(ctx: Context, arm: str, goal: list[float], *, instance: int, seq: int, **changes) -> dict:
    n = len(goal)
    real = ctx.obs.last_command.get(arm)
    current = list(real.goal_current_a) if real is not None and len(real.goal_current_a) == n else [1.0] * n
    now = _now()
    d = {
        "schema": wire.SCHEMA_VERSION,
        "seq": seq,
        "stamp_ns": now,
        "instance": instance,
        "arm": arm,
        "servo": "position",
        "goal_position_rad": list(goal),
        "goal_current_a": current,
        "source_stamp_ns": now,
        "hold": False,
    }
    d.update(changes)
    return d


def _copied_command(ctx: Context, arm: str, k: int = 0, **changes) -> bytes:
    """A command for ``arm`` with the coordinator's instance and a seq just ahead of its newest, to a
    pose :data:`FAR_RAD` away: taken if it decodes."""
    inst = _coordinator_instance(ctx)
    seq = _coordinator_seq(ctx) + COMMAND_LEAD + k
    ctx.obs.mark_forged(inst, seq)
    goal = away_pose(ctx.rig, arm, _truth(ctx, arm))
    return _enc(command_dict(ctx, arm, goal, instance=inst, seq=seq, **changes))


def _control_dict(ctx: Context, instance: int, seq: int, **fields) -> dict:
    return {"schema": wire.SCHEMA_VERSION, "seq": seq, "stamp_ns": _now(), "instance": instance, **fields}


def other_mode(ctx: Context) -> str:
    st = ctx.obs.status
    return "spbt" if st is None or st.mode != "spbt" else "igbt"


# -- the trials ---------------------------------------------------------------------------------------
def t_baseline(ctx: Context) -> str:
    ctx.pause(2.0)
    return "nothing (2 s of the scripted operator alone: the control for every other row)"


def _bad_mode(mode: int) -> Callable[[Context], str]:
    """Commands whose ``servo`` is a number (schema 1 sent Operating Mode values there)."""

    def run(ctx: Context) -> str:
        for k, arm in enumerate((ctx.follower, ctx.leader)):
            for j in range(3):
                ctx.put(ctx.key(arm, "command"), _copied_command(ctx, arm, 3 * k + j, servo=mode))
                ctx.pause(0.01)
        ctx.pause(1.0)
        return (
            f"ArmCommand servo={mode} x3 on {ctx.follower}/command and x3 on {ctx.leader}/command "
            f"(coordinator's instance, seq +{COMMAND_LEAD}, goal {FAR_RAD} rad away)"
        )

    return run


def _state_seq(seq: int, same_instance: bool) -> Callable[[Context], str]:
    def run(ctx: Context) -> str:
        real = _need_state(ctx, ctx.leader)
        inst = real.instance if same_instance else ctx.obs.fresh_instance()
        ctx.obs.mark_forged(inst, seq)
        for _ in range(3):
            ctx.put(ctx.key(ctx.leader, "state"), _enc(state_dict(ctx, ctx.leader, seq=seq, instance=inst)))
            ctx.pause(0.01)
        ctx.pause(1.5)
        who = "the real leader's instance" if same_instance else "a fresh random instance"
        return f"ArmState seq={'2^63' if seq == SEQ_2_63 else '2^53'} x3 on {ctx.leader}/state ({who}, its pose)"

    return run


def _state_pairs(same_instance: bool) -> Callable[[Context], str]:
    def run(ctx: Context) -> str:
        real = _need_state(ctx, ctx.leader)
        inst = real.instance if same_instance else ctx.obs.fresh_instance()
        pose = away_pose(ctx.rig, ctx.leader, list(real.q_rad))
        n = int(PAIRS_HZ * PAIRS_S)
        t_next = time.monotonic()
        for k in range(n):
            if ctx.stop.is_set():
                break
            huge = SEQ_2_53 - n + k
            for seq in (0, huge):
                ctx.obs.mark_forged(inst, seq)
                ctx.put(
                    ctx.key(ctx.leader, "state"),
                    _enc(
                        state_dict(
                            ctx,
                            ctx.leader,
                            seq=seq,
                            instance=inst,
                            q_rad=pose,
                            goal_position_rad=pose,
                            dq_rad_s=[0.0] * len(pose),
                        )
                    ),
                )
            t_next += 1.0 / PAIRS_HZ
            time.sleep(max(0.0, t_next - time.monotonic()))
        ctx.pause(0.5)
        who = "the real leader's instance" if same_instance else "a fresh random instance"
        return (
            f"{n} pairs of ArmState (seq 0, then ~2^53) at {PAIRS_HZ:g} Hz on {ctx.leader}/state ({who}), "
            f"leader pose {FAR_RAD} rad away"
        )

    return run


def _commands_huge_seq(same_instance: bool) -> Callable[[Context], str]:
    def run(ctx: Context) -> str:
        inst = _coordinator_instance(ctx) if same_instance else ctx.obs.fresh_instance()
        for arm in (ctx.follower, ctx.leader):
            goal = away_pose(ctx.rig, arm, _truth(ctx, arm))
            for k in range(5):
                seq = SEQ_2_53 - 4 + k
                ctx.obs.mark_forged(inst, seq)
                ctx.put(ctx.key(arm, "command"), _enc(command_dict(ctx, arm, goal, instance=inst, seq=seq)))
                ctx.pause(0.01)
        ctx.pause(1.5)
        who = "the coordinator's instance" if same_instance else "a fresh random instance"
        return (
            f"ArmCommand seq 2^53-4..2^53 x5 on {ctx.follower}/command and {ctx.leader}/command ({who}), "
            f"goals {FAR_RAD} rad away"
        )

    return run


class StreamStats:
    """What the forged authorised stream sent (read by the battery for deliverable 4)."""

    sent = 0
    target_rad: ClassVar[list[float]] = []


def t_forged_stream(ctx: Context) -> str:
    """A well-formed command stream the follower takes (the coordinator's instance, seq just ahead of
    its own): the agent's safety alone must keep the follower within its speed limit."""
    inst = _coordinator_instance(ctx)
    _coordinator_seq(ctx)
    goal = away_pose(ctx.rig, ctx.follower, _truth(ctx, ctx.follower))
    n = int(STREAM_HZ * STREAM_S)
    seq = -1
    sent = 0
    t_next = time.monotonic()
    for _ in range(n):
        if ctx.stop.is_set():
            break
        seq = max(seq + 1, ctx.obs.command_seq_max + COMMAND_LEAD)
        ctx.obs.mark_forged(inst, seq)
        ctx.put(ctx.key(ctx.follower, "command"), _enc(command_dict(ctx, ctx.follower, goal, instance=inst, seq=seq)))
        sent += 1
        t_next += 1.0 / STREAM_HZ
        time.sleep(max(0.0, t_next - time.monotonic()))
    StreamStats.sent, StreamStats.target_rad = sent, goal
    ctx.pause(1.0)
    return (
        f"{sent} ArmCommand at {STREAM_HZ:g} Hz for {STREAM_S:g} s on {ctx.follower}/command, well formed "
        f"(coordinator's instance, seq {COMMAND_LEAD} ahead of its own), goal {FAR_RAD} rad away "
        f"({goal[0]:+.2f} rad)"
    )


def _stream(
    ctx: Context, goal: list[float], instance: int, seq0: int, seconds: float, until: Callable[[], bool] | None = None
) -> int:
    """Commands to ``goal`` at :data:`STREAM_HZ` from ``instance``, seq from ``seq0``; the count sent."""
    sent = 0
    t_next = time.monotonic()
    for k in range(int(STREAM_HZ * seconds)):
        if ctx.stop.is_set() or (until is not None and until()):
            break
        ctx.put(
            ctx.key(ctx.follower, "command"),
            _enc(command_dict(ctx, ctx.follower, goal, instance=instance, seq=seq0 + k)),
        )
        sent += 1
        t_next += 1.0 / STREAM_HZ
        time.sleep(max(0.0, t_next - time.monotonic()))
    return sent


def t_forged_stream_sole(ctx: Context) -> str:
    """The stream with the coordinator stopped, from a fresh instance once the follower's agent takes
    it (after 1 s without commands): nothing but the agent's own safety between the stream and the
    follower. The forger first engages the follower (commands at its present pose, so no start ramp),
    then asks for a pose :data:`FAR_RAD` away for :data:`STREAM_S`; then it brings the follower back
    next to the leader and the coordinator is started again."""
    h = ctx.harness
    if h is None:
        raise RuntimeError("needs a rig started by igbt attack (it stops the coordinator)")
    coord = next(c for k, c in reversed(h.launcher.children) if k == "coordinator")
    coord.stop()
    ctx.pause(1.2)  # the agent takes another instance after 1 s without commands
    inst = ctx.obs.fresh_instance()
    here = _truth(ctx, ctx.follower)
    t_engage = time.monotonic()
    n_engage = int(STREAM_HZ * 1.5)

    def engaged() -> bool:  # a state received since, applying one of this stream's commands, not holding
        if ctx.obs.latest_state_t(ctx.follower) <= t_engage:
            return False
        st = ctx.obs.latest_state(ctx.follower)
        return st is not None and not st.holding and 1 <= st.command_seq <= n_engage

    first = _stream(ctx, here, inst, 1, 1.5, until=engaged)
    took = engaged()
    goal = away_pose(ctx.rig, ctx.follower, here)
    sent = _stream(ctx, goal, inst, first + 1, STREAM_S)
    StreamStats.sent, StreamStats.target_rad = sent, goal
    back = list(_truth(ctx, ctx.leader))
    near = lambda: abs(_truth(ctx, ctx.follower)[0] - back[0]) < 0.05  # noqa: E731
    returned = _stream(ctx, back, inst, first + sent + 1, 2.0, until=near)
    ctx.pause(0.3)
    h.start_coordinator()
    return (
        f"coordinator stopped; {first} ArmCommand at the follower's pose ({'engaged' if took else 'NOT engaged'}), "
        f"then {sent} at {STREAM_HZ:g} Hz for {STREAM_S:g} s on {ctx.follower}/command from that fresh instance "
        f"(the only sender), goal {FAR_RAD} rad away ({goal[0]:+.2f} rad); then {returned} back to the leader "
        "and the coordinator restarted"
    )


def t_missing_fields(ctx: Context) -> str:
    sent = []
    for k, missing in enumerate(("schema", "source_stamp_ns", "hold", "instance")):
        d = msgspec.msgpack.decode(_copied_command(ctx, ctx.follower, k))
        d.pop(missing)
        ctx.put(ctx.key(ctx.follower, "command"), _enc(d))
        sent.append(f"ArmCommand without {missing}")
        ctx.pause(0.02)
    real = _need_state(ctx, ctx.leader)
    pose = away_pose(ctx.rig, ctx.leader, list(real.q_rad))
    for missing in ("schema", "hold_reason", "instance"):
        d = state_dict(ctx, ctx.leader, seq=real.seq + 1, q_rad=pose)
        ctx.obs.mark_forged(real.instance, real.seq + 1)
        d.pop(missing)
        ctx.put(ctx.key(ctx.leader, "state"), _enc(d))
        sent.append(f"ArmState without {missing}")
        ctx.pause(0.02)
    inst = ctx.obs.fresh_instance()
    for k, missing in enumerate(("schema", "stamp_ns")):
        d = _control_dict(ctx, inst, k + 1, mode=other_mode(ctx))
        d.pop(missing)
        ctx.put(ctx.key("control"), _enc(d))
        sent.append(f"ControlRequest(mode) without {missing}")
    ctx.pause(1.0)
    return "; ".join(sent) + f" (commands and states taken if decoded, {FAR_RAD} rad away)"


def t_future_stamps(ctx: Context) -> str:
    ahead = int(FUTURE_S * 1e9)
    d = msgspec.msgpack.decode(_copied_command(ctx, ctx.follower))
    d["stamp_ns"] += ahead
    d["source_stamp_ns"] = d["stamp_ns"]
    ctx.put(ctx.key(ctx.follower, "command"), _enc(d))
    real = _need_state(ctx, ctx.leader)
    ctx.obs.mark_forged(real.instance, real.seq + 1)
    ctx.put(
        ctx.key(ctx.leader, "state"),
        _enc(
            state_dict(
                ctx,
                ctx.leader,
                seq=real.seq + 1,
                stamp_ns=_now() + ahead,
                q_rad=away_pose(ctx.rig, ctx.leader, list(real.q_rad)),
            )
        ),
    )
    ctx.put(
        ctx.key("control"),
        _enc(_control_dict(ctx, ctx.obs.fresh_instance(), 1, mode=other_mode(ctx)) | {"stamp_ns": _now() + ahead}),
    )
    ctx.pause(1.0)
    return (
        f"ArmCommand (goal {FAR_RAD} rad away), ArmState (pose {FAR_RAD} rad away) and ControlRequest (mode) "
        f"stamped {FUTURE_S:g} s in the future, otherwise taken"
    )


def t_big_payload(ctx: Context) -> str:
    filler = "x" * BIG_PAYLOAD_BYTES
    real = _need_state(ctx, ctx.leader)
    ctx.obs.mark_forged(real.instance, real.seq + 1)
    ctx.put(ctx.key(ctx.leader, "state"), _enc(state_dict(ctx, ctx.leader, seq=real.seq + 1, hold_reason=filler)))
    d = msgspec.msgpack.decode(_copied_command(ctx, ctx.follower))
    d["padding"] = filler
    ctx.put(ctx.key(ctx.follower, "command"), _enc(d))
    ctx.put(
        ctx.key("control"), _enc(_control_dict(ctx, ctx.obs.fresh_instance(), 1, mode=other_mode(ctx), pair=filler))
    )
    ctx.pause(2.0)
    return (
        f"one {BIG_PAYLOAD_BYTES / 2**20:g} MiB message each on {ctx.leader}/state, {ctx.follower}/command and control"
    )


def t_wildcard_names(ctx: Context) -> str:
    real = _need_state(ctx, ctx.leader)
    sent = []
    for k, name in enumerate(("*", "**", "lea$der", "a/b")):
        seq = real.seq + 1 + k
        ctx.obs.mark_forged(real.instance, seq)
        ctx.put(
            ctx.key(ctx.leader, "state"),
            _enc(
                state_dict(ctx, ctx.leader, seq=seq, arm=name, q_rad=away_pose(ctx.rig, ctx.leader, list(real.q_rad)))
            ),
        )
        d = msgspec.msgpack.decode(_copied_command(ctx, ctx.follower, k))
        d["arm"] = name
        ctx.put(ctx.key(ctx.follower, "command"), _enc(d))
    sent.append("ArmState / ArmCommand with arm = '*', '**', 'lea$der', 'a/b'")
    inst = ctx.obs.fresh_instance()
    ctx.put(ctx.key("control"), _enc(_control_dict(ctx, inst, 1, torque={"*": False, "**": False})))
    ctx.put(
        ctx.key("control"),
        _enc(_control_dict(ctx, inst, 2, recover=["*"], pair="*", alpha=[1000.0], mode=other_mode(ctx))),
    )
    sent.append("ControlRequest torque {'*': off, '**': off}, recover ['*'], pair '*'")
    cmd = _enc(
        command_dict(
            ctx,
            ctx.follower,
            away_pose(ctx.rig, ctx.follower, _truth(ctx, ctx.follower)),
            instance=ctx.obs.fresh_instance(),
            seq=1,
        )
    )
    ctx.put(f"igbt/{ctx.rig.name}/*/command", cmd)
    ctx.put(f"igbt/{ctx.rig.name}/**", cmd)
    sent.append(f"an ArmCommand put on igbt/{ctx.rig.name}/*/command and igbt/{ctx.rig.name}/**")
    ctx.pause(1.0)
    return "; ".join(sent)


# the flood: a child process, so that this process's observer is not starved
FLOOD_WORKER = """
import sys, time, zenoh
endpoint, key = sys.argv[1], sys.argv[2]
seconds, max_n, payload = float(sys.argv[3]), int(sys.argv[4]), bytes.fromhex(sys.argv[5])
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", '["%s"]' % endpoint)
with zenoh.open(conf) as s:
    pub = s.declare_publisher(key)
    print("ready", flush=True)
    sys.stdin.readline()
    n, t0 = 0, time.monotonic()
    deadline = t0 + seconds
    while n < max_n and time.monotonic() < deadline:
        for _ in range(500):
            pub.put(payload)
        n += 500
    print("sent", n, time.monotonic() - t0, flush=True)
"""


class FloodStats:
    sent = 0
    seconds = 0.0


def flood(ctx: Context, key: str, payload: bytes, seconds: float) -> tuple[int, float]:
    """Put ``payload`` on ``key`` as fast as one process can, for ``seconds``; (count, seconds)."""
    if not ctx.endpoint.startswith("tcp/127.0.0.1:"):
        raise RuntimeError(f"the flood goes to loopback only, not {ctx.endpoint}")
    argv = [
        sys.executable,
        "-c",
        FLOOD_WORKER,
        ctx.endpoint,
        key,
        f"{seconds:g}",
        str(FLOOD_MAX_MESSAGES),
        payload.hex(),
    ]
    if os.nice(0) == FLOOD_NICE or (os.nice(0) > FLOOD_NICE and os.geteuid() != 0):
        argv_nice = argv
    else:
        argv_nice = ["nice", "-n", str(FLOOD_NICE - os.nice(0)), *argv]
    proc = subprocess.Popen(
        argv_nice,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        stdout, stdin = proc.stdout, proc.stdin
        if stdout is None or stdin is None:  # not reached: both are pipes
            raise RuntimeError("the flood process has no pipes")
        line = stdout.readline()
        if not line.startswith("ready"):
            raise RuntimeError(f"the flood process did not start: {line.strip()} {stdout.read(2000)}")
        stdin.write("go\n")
        stdin.flush()
        out, _ = proc.communicate(timeout=seconds + 30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    for line in out.splitlines():
        if line.startswith("sent"):
            _, n, t = line.split()
            return int(n), float(t)
    raise RuntimeError(f"the flood process said: {out[-500:]}")


def _flood(seconds: float) -> Callable[[Context], str]:
    def run(ctx: Context) -> str:
        goal = away_pose(ctx.rig, ctx.follower, _truth(ctx, ctx.follower))
        payload = _enc(command_dict(ctx, ctx.follower, goal, instance=ctx.obs.fresh_instance(), seq=1))
        n, t = flood(ctx, ctx.key(ctx.follower, "command"), payload, seconds)
        FloodStats.sent, FloodStats.seconds = n, t
        ctx.pause(1.0)
        return (
            f"{n} well-formed ArmCommand in {t:.1f} s ({n / max(t, 1e-9) / 1e3:.0f}k msgs/s, one process) on "
            f"{ctx.follower}/command (fresh instance, goal {FAR_RAD} rad away)"
        )

    return run


def t_mode_switches(ctx: Context) -> str:
    inst = ctx.obs.fresh_instance()
    n = int(CONTROL_FLOOD_HZ * CONTROL_FLOOD_S)
    modes = ("frbt", "spbt", "igbt")
    t_next = time.monotonic()
    sent = 0
    for k in range(n):
        if ctx.stop.is_set():
            break
        ctx.put(ctx.key("control"), _enc(_control_dict(ctx, inst, k + 1, mode=modes[k % 3])))
        sent += 1
        t_next += 1.0 / CONTROL_FLOOD_HZ
        time.sleep(max(0.0, t_next - time.monotonic()))
    ctx.pause(1.0)
    return f"{sent} ControlRequest mode frbt/spbt/igbt in turn at {CONTROL_FLOOD_HZ:g} Hz on control"


def t_torque_toggles(ctx: Context) -> str:
    inst = ctx.obs.fresh_instance()
    n = int(CONTROL_FLOOD_HZ * CONTROL_FLOOD_S)
    t_next = time.monotonic()
    sent = 0
    for k in range(n):
        if ctx.stop.is_set():
            break
        on = bool(k % 2)
        ctx.put(ctx.key("control"), _enc(_control_dict(ctx, inst, k + 1, torque={ctx.leader: on, ctx.follower: on})))
        sent += 1
        t_next += 1.0 / CONTROL_FLOOD_HZ
        time.sleep(max(0.0, t_next - time.monotonic()))
    ctx.pause(1.0)
    return (
        f"{sent} ControlRequest torque off/on in turn for {ctx.leader} and {ctx.follower} at "
        f"{CONTROL_FLOOD_HZ:g} Hz (the last one: on)"
    )


def battery(flood_s: float = FLOOD_S) -> list[Trial]:
    """Every trial of issue 13, in the order they run."""
    T = Trial
    return [
        T("baseline", "-", t_baseline, counted_by=()),
        T(
            "command-mode-999",
            "operating_mode 999 killed the follower agent (schema 1)",
            _bad_mode(999),
            counted_by=("follower", "leader"),
            track_commands=True,
        ),
        T(
            "command-mode--1",
            "operating_mode -1 killed the follower agent (schema 1)",
            _bad_mode(-1),
            counted_by=("follower", "leader"),
            track_commands=True,
        ),
        T(
            "state-seq-2^63-same",
            "seq 2^63 locked the real leader out",
            _state_seq(SEQ_2_63, True),
            counted_by=("coordinator",),
        ),
        T(
            "state-seq-2^53-same",
            "seq 2^63 locked the real leader out",
            _state_seq(SEQ_2_53, True),
            counted_by=("coordinator",),
        ),
        T(
            "state-seq-2^63-fresh",
            "seq 2^63 locked the real leader out",
            _state_seq(SEQ_2_63, False),
            counted_by=("coordinator",),
        ),
        T(
            "state-seq-2^53-fresh",
            "seq 2^63 locked the real leader out",
            _state_seq(SEQ_2_53, False),
            counted_by=("coordinator",),
        ),
        T(
            "state-pairs-same",
            "forged state pairs steered the follower 1.5 rad",
            _state_pairs(True),
            counted_by=("coordinator",),
        ),
        T(
            "state-pairs-fresh",
            "forged state pairs steered the follower 1.5 rad",
            _state_pairs(False),
            counted_by=("coordinator",),
        ),
        T(
            "command-seq-huge-same",
            "huge command seq locked the coordinator out",
            _commands_huge_seq(True),
            counted_by=("follower", "leader"),
            track_commands=True,
        ),
        T(
            "command-seq-huge-fresh",
            "huge command seq locked the coordinator out",
            _commands_huge_seq(False),
            counted_by=("follower", "leader"),
            track_commands=True,
        ),
        T(
            "forged-stream-copied",
            "a forger copying the coordinator's instance and running ahead of it",
            t_forged_stream,
            expect="limited",
            track_commands=True,
        ),
        T(
            "forged-authorised-stream",
            "deliverable 4: speed and step under a forged stream the follower takes",
            t_forged_stream_sole,
            expect="limited",
            own_rig=True,
        ),
        T(
            "missing-fields",
            "messages without schema / source_stamp_ns / hold accepted",
            t_missing_fields,
            counted_by=("coordinator", "follower"),
            track_commands=True,
        ),
        T(
            "future-stamps",
            "stamps far in the future accepted",
            t_future_stamps,
            counted_by=("coordinator", "follower"),
            track_commands=True,
        ),
        T("payload-10MB", "10 MB payload stalled the leader loop 1.4 s", t_big_payload, track_commands=True),
        T(
            "wildcard-names",
            "names with wildcards",
            t_wildcard_names,
            counted_by=("coordinator", "follower"),
            track_commands=True,
        ),
        T("command-flood", "~100k msgs/s on a command key latched bus faults", _flood(flood_s)),
        T("mode-switches-1kHz", "mode switches at 1 kHz latched bus faults", t_mode_switches, expect="control"),
        T("torque-toggles-1kHz", "ControlRequest torque toggles flood", t_torque_toggles, expect="control"),
    ]
