"""Drive the follower(s) of a rig along a recorded episode's actions, through their agents.

The drive publishes one :class:`agents.messages.ArmCommand` per follower per dataset frame
(at the dataset's fps in wall time; ``speed`` scales the episode's clock): operating mode 5
(current-based position) with the follower's full current limit and the recorded goal
positions (``action``). Each follower's agent applies its usual safety (agents/safety.py):
goals clamped to the joint limits and to ``max_step_rad`` per tick, the ramp at engage, and the
deadman hold as soon as the drive stops publishing.

Before the first frame (:meth:`FollowerDrive.preflight`), the drive refuses:

- while a coordinator is alive (its liveliness token ``igbt/<rig>/alive/coordinator``) or
  anyone else publishes commands for a follower: two command sources would fight;
- a follower with no state (agent not running), with a fault, or stopped;
- a real arm without ``real=True`` (``--real``). A follower counts as emulated only if its
  emulated bus publishes ``igbt/<rig>/<arm>/sim/world`` and that world's position matches the
  agent's state: a real bus has no world, and an emulator beside a real bus disagrees with it;
- a follower far from the first frame whose agent is set to ``start = "refuse"``.

A follower far from the first frame (more than its ``start_tolerance_rad``) with
``start = "ramp"`` is engaged first: the drive holds the first frame's goal and the agent ramps
there at ``ramp_speed_rad_s``; the episode starts once every follower is there.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from functools import partial

import msgspec
import numpy as np
import zenoh

from agents import delivery, rig_clock
from agents import messages as wire
from agents.errors import IgbtError
from server.gravity import full_current_limit_a
from server.recording.replay_model import EpisodeModel

EMULATED_MATCH_RAD = 0.05
"""An emulator's world and the agent's state agree within this when the agent drives that emulator."""


class DriveRefused(IgbtError):
    """The drive did not start (or stopped): the message says why and what to do."""


class DriveOptions(msgspec.Struct, frozen=True, kw_only=True):
    speed: float = 1.0
    real: bool = False
    """Allow driving followers that are not emulated."""
    check_s: float = 0.6
    """How long the preflight listens for states, worlds and other command publishers."""
    state_timeout_s: float = 5.0
    engage_timeout_s: float = 30.0
    """Longest wait for the ramp to the first frame."""


@dataclass
class DriveResult:
    frames: int = 0
    """Commands published per follower during the episode."""
    ramp_s: float = 0.0
    """Time spent engaging (ramp to the first frame)."""
    duration_s: float = 0.0
    stopped_early: str = ""
    holds: int = 0
    """Follower states that reported a hold during the episode (e.g. a late command)."""
    notes: list[str] = field(default_factory=list)
    sent: list[tuple[int, int]] = field(default_factory=list)
    """(wall clock ``time.time_ns()``, frame index) of every published episode frame."""


class _Watch:
    """Latest states and worlds of the followers, other command publishers and live processes."""

    def __init__(self, model: EpisodeModel, session: zenoh.Session) -> None:
        rig = model.rig.name
        self.followers = [p.follower for p in model.layout.pairs]
        self.states: dict[str, wire.ArmState] = {}
        self.worlds: dict[str, wire.SimWorldState] = {}
        self.alive: set[str] = set()
        self.foreign: dict[str, int] = {}
        self.own_seqs: set[int] = set()
        self.lock = threading.Lock()
        dec_s, dec_w = wire.WireDecoder(wire.ArmState), wire.WireDecoder(wire.SimWorldState)
        dec_c = wire.WireDecoder(wire.ArmCommand)
        self._subs = []
        for arm in self.followers:
            self._subs.append(
                session.declare_subscriber(wire.key(rig, arm, "state"), partial(self._put, self.states, dec_s))
            )
            self._subs.append(
                session.declare_subscriber(wire.key(rig, arm, "sim", "world"), partial(self._put, self.worlds, dec_w))
            )
            self._subs.append(
                session.declare_subscriber(wire.key(rig, arm, "command"), partial(self._on_command, dec_c))
            )
        prefix = wire.key(rig, "alive") + "/"

        def on_alive(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).removeprefix(prefix)
            with self.lock:
                (self.alive.add if sample.kind == zenoh.SampleKind.PUT else self.alive.discard)(name)

        self._subs.append(session.liveliness().declare_subscriber(wire.key(rig, "alive", "**"), on_alive, history=True))

    def _put(self, into: dict, decoder: wire.WireDecoder, sample: zenoh.Sample) -> None:
        msg = decoder.try_decode(sample.payload.to_bytes())
        if msg is not None:
            with self.lock:
                into[msg.arm] = msg

    def _on_command(self, decoder: wire.WireDecoder, sample: zenoh.Sample) -> None:
        msg = decoder.try_decode(sample.payload.to_bytes())
        if msg is None:
            return
        with self.lock:
            if msg.seq not in self.own_seqs:
                self.foreign[msg.arm] = self.foreign.get(msg.arm, 0) + 1

    def state(self, arm: str) -> wire.ArmState | None:
        with self.lock:
            return self.states.get(arm)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except zenoh.ZError:
                pass


def _hold_reason(st: wire.ArmState | None) -> str:
    return st.hold_reason if st is not None else "no state"


class FollowerDrive:
    """Publishes an episode's actions to its rig's followers; see the module docstring."""

    def __init__(self, model: EpisodeModel, session: zenoh.Session, options: DriveOptions | None = None) -> None:
        self.model = model
        self.rig = model.rig
        self.options = options or DriveOptions()
        if not 0.05 <= self.options.speed <= 4.0:
            raise DriveRefused(f"--speed {self.options.speed} is outside 0.05..4: choose a speed in that range")
        self.session = session
        self.watch = _Watch(model, session)
        self.followers = self.watch.followers
        self.limit_a = {}
        for arm in self.followers:
            joints = self.rig.arm(arm).bus.joints
            self.limit_a[arm] = full_current_limit_a([j.model for j in joints], [j.servos for j in joints])
        self._pubs = {
            arm: delivery.sample_publisher(session, wire.key(self.rig.name, arm, "command")) for arm in self.followers
        }
        self._instance = wire.new_instance()
        """This drive's own sender instance (docs/protocol.md): an agent takes it once the previous
        sender has been silent for a second."""
        self._seq = time.time_ns() // 1000
        """Sequence numbers start at the wall clock in µs: apart from any coordinator's counter, so
        that the watch tells this drive's commands from another sender's."""
        self._token: zenoh.LivelinessToken | None = None
        self.t_s = 0.0
        """The episode time of the newest published frame (the replay page's clock)."""
        self.engaging = False
        self.done = threading.Event()

    # -- checks -------------------------------------------------------------------------------
    def _others_alive(self) -> list[str]:
        with self.watch.lock:
            return sorted(n for n in self.watch.alive if n in ("coordinator", "replay"))

    def preflight(self) -> list[str]:
        """Refuse (raise :class:`DriveRefused`) or return notes on what will happen."""
        opts, rig = self.options, self.rig
        deadline = time.monotonic() + opts.state_timeout_s
        t_check = time.monotonic() + opts.check_s
        while time.monotonic() < deadline:
            if time.monotonic() >= t_check and all(self.watch.state(a) for a in self.followers):
                break
            time.sleep(0.05)
        others = self._others_alive()
        if "coordinator" in others:
            raise DriveRefused(
                f"a coordinator is running for rig {rig.name!r} (its liveliness token "
                f"{wire.key(rig.name, 'alive', 'coordinator')} is up) and commands the followers: "
                "stop it first (Ctrl+C in its terminal, or stop `igbt demo`/`igbt record`), keep the "
                "router and the follower's agent running, then run replay --drive again"
            )
        if "replay" in others:
            raise DriveRefused(
                f"another `igbt replay --drive` is driving rig {rig.name!r} "
                f"({wire.key(rig.name, 'alive', 'replay')} is up): stop it first"
            )
        with self.watch.lock:
            foreign = dict(self.watch.foreign)
        if foreign:
            arms = ", ".join(f"{a} ({n} commands in {opts.check_s:.1f} s)" for a, n in foreign.items())
            raise DriveRefused(
                f"someone else publishes commands for {arms} on "
                f"{wire.key(rig.name, '<arm>', 'command')}: stop that process (a coordinator "
                "on another machine or a script) before replay --drive"
            )
        notes = []
        first = self.model.actions(0)
        for arm in self.followers:
            st = self.watch.state(arm)
            if st is None:
                raise DriveRefused(
                    f"no state from follower {arm!r} on {wire.key(rig.name, arm, 'state')} within "
                    f"{opts.state_timeout_s:.0f} s: start its agent (`igbt agent --config "
                    f"{rig.path} --arm {arm}`) and check that replay connects to the same Zenoh "
                    "router (--router)"
                )
            if st.fault:
                raise DriveRefused(f"follower {arm!r} reports a fault: {st.fault}. Fix it and restart its agent")
            if st.hold_reason == "stop button":
                raise DriveRefused(f"the stop is engaged on rig {rig.name!r}: release it (UI 'Release stop') first")
            if not all(st.torque_on):
                raise DriveRefused(f"follower {arm!r} has torque off on some joints: turn torque on first")
            world = self.watch.worlds.get(arm)
            emulated = (
                world is not None
                and len(world.q_rad) == len(st.q_rad)
                and float(np.max(np.abs(np.subtract(world.q_rad, st.q_rad)))) < EMULATED_MATCH_RAD
            )
            if not emulated and not opts.real:
                why = (
                    ("its emulated bus publishes no " + wire.key(rig.name, arm, "sim", "world"))
                    if world is None
                    else "the emulator's world position differs from the agent's state (the agent is on another bus)"
                )
                raise DriveRefused(
                    f"follower {arm!r} looks like a real arm ({why}): driving a real arm needs "
                    "--real; clear its workspace, keep a hand on the stop, then add --real"
                )
            notes.append(f"{arm}: {'emulated' if emulated else 'REAL arm (--real)'}")
            cfg = rig.arm(arm)
            gap = np.asarray(first[arm]) - np.asarray(st.q_rad)
            far = np.flatnonzero(np.abs(gap) > cfg.start_tolerance_rad)
            if far.size:
                joints = ", ".join(f"{cfg.joint_names[k]} ({gap[k]:+.2f} rad)" for k in far)
                if cfg.start == "refuse":
                    raise DriveRefused(
                        f"follower {arm!r} is far from the episode's first frame at {joints} and its "
                        "agent refuses to engage there (start = 'refuse'): move it within "
                        f"{cfg.start_tolerance_rad} rad of the first frame, or set start = 'ramp'"
                    )
                slow = (float(np.max(np.abs(gap[far]))) - cfg.start_tolerance_rad) / cfg.ramp_speed_rad_s
                notes.append(
                    f"{arm} is far from the first frame at {joints}: its agent ramps there at "
                    f"{cfg.ramp_speed_rad_s} rad/s (about {slow:.1f} s) before the episode starts"
                )
        return notes

    # -- publishing -----------------------------------------------------------------------------
    def _publish(self, i: int) -> None:
        now = rig_clock.now_ns()
        for arm, q in self.model.actions(i).items():
            self._seq += 1
            with self.watch.lock:
                self.watch.own_seqs.add(self._seq)
            self._pubs[arm].put(
                wire.encode(
                    wire.ArmCommand(
                        seq=self._seq,
                        stamp_ns=now,
                        instance=self._instance,
                        arm=arm,
                        servo="position",
                        goal_position_rad=[float(v) for v in q],
                        goal_current_a=self.limit_a[arm].tolist(),
                    )
                )
            )

    def _interrupted(self) -> str:
        if "coordinator" in self._others_alive():
            return "a coordinator started: the drive stopped so that only one process commands the follower"
        with self.watch.lock:
            foreign = dict(self.watch.foreign)
        if foreign:
            return f"another process started publishing commands for {', '.join(foreign)}"
        for arm in self.followers:
            st = self.watch.state(arm)
            if st is not None and st.fault:
                return f"follower {arm!r} faulted: {st.fault}"
            if st is not None and st.hold_reason == "stop button":
                return "the stop button was pressed"
        return ""

    def _engaged(self, first: dict[str, np.ndarray]) -> bool:
        for arm in self.followers:
            st = self.watch.state(arm)
            tol = self.rig.arm(arm).start_tolerance_rad
            if st is None or st.holding or np.max(np.abs(np.asarray(st.q_rad) - first[arm])) > tol:
                return False
        return True

    def run(self, stop: threading.Event | None = None) -> DriveResult:
        """Engage at the first frame, then play every frame; returns when done (or stopped)."""
        stop = stop or threading.Event()
        res = DriveResult()
        period = 1.0 / self.model.fps
        token = self._token = self.session.liveliness().declare_token(wire.key(self.rig.name, "alive", "replay"))
        try:
            first = self.model.actions(0)
            t0 = time.monotonic()
            self.engaging = True
            next_t = t0
            while not self._engaged(first):
                why = self._interrupted()
                if why or stop.is_set():
                    res.stopped_early = why or "stopped"
                    return res
                if time.monotonic() - t0 > self.options.engage_timeout_s:
                    sts = {a: _hold_reason(self.watch.state(a)) for a in self.followers}
                    raise DriveRefused(
                        f"the followers did not reach the episode's first frame within "
                        f"{self.options.engage_timeout_s:.0f} s ({sts}): check for an obstacle "
                        "in the way or the arm's joint limits"
                    )
                self._publish(0)
                next_t += period
                time.sleep(max(next_t - time.monotonic(), 0.0))
            self.engaging = False
            res.ramp_s = time.monotonic() - t0
            if res.ramp_s > 0.2:
                res.notes.append(f"engaged at the first frame after {res.ramp_s:.1f} s")
            start = time.monotonic()
            next_t = start
            k = 0
            while not stop.is_set():
                t_ep = (time.monotonic() - start) * self.options.speed
                i = min(round(t_ep * self.model.fps), self.model.n - 1)
                self._publish(i)
                res.sent.append((time.time_ns(), i))
                self.t_s = i / self.model.fps
                res.frames += 1
                if k % 5 == 0:
                    why = self._interrupted()
                    if why:
                        res.stopped_early = why
                        break
                    for arm in self.followers:
                        st = self.watch.state(arm)
                        if st is not None and st.holding:
                            res.holds += 1
                k += 1
                if i >= self.model.n - 1:
                    break
                next_t += period
                time.sleep(max(next_t - time.monotonic(), 0.0))
            if stop.is_set() and not res.stopped_early:
                res.stopped_early = "stopped"
            res.duration_s = time.monotonic() - start
            return res
        finally:
            self.done.set()
            try:
                token.undeclare()
            except zenoh.ZError:
                pass

    def close(self) -> None:
        self.watch.close()
        for p in self._pubs.values():
            try:
                p.undeclare()
            except zenoh.ZError:
                pass
