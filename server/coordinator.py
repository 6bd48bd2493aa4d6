"""The coordinator: couples each leader to its follower with SPBT, FRBT or IGBT.

On every new follower state it publishes the leader's command (goal
``y_f / beta``, gate ``|alpha (i_f - i_ff)|`` with the gravity feedforward
``i_ff`` from the follower's URDF); on every new leader state the follower's
(goal ``beta y_l``). With ``coordinator.rate_hz`` set it does both at that fixed
rate instead. A pair whose states are stale, whose agent has lost its
liveliness token, that reports a fault, or that is stopped gets hold commands:
the follower holds, the leader's gate closes. Settings change live through
``igbt/<rig>/control``; status goes out on ``igbt/<rig>/coordinator/status``.

A pair's follower is driven by its leader (``teleop``, the default) or by a policy (``policy``,
``ControlRequest.source``): then the follower's goal is the path server/control/policy.py makes
of the ``PolicyAction`` targets on ``igbt/<rig>/<follower>/policy`` (interpolated, start-pose
guarded, a policy deadman), and the leader mirrors the follower (goal ``y_f / beta``) with a low
current limit, so the operator sees and feels what the policy does. Handing back to ``teleop``
ramps the follower's goal to the leader's at the follower's ``ramp_speed_rad_s``.

Its clock is the rig's (agents/rig_clock.py): it answers ``igbt/<rig>/clock`` and every other
process stamps with its estimate of this clock, so the age checks hold across machines whose
wall clocks disagree.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import threading
import time
from collections import Counter

import numpy as np
import zenoh

from agents import delivery, rig_clock
from agents import messages as wire
from agents.clock_sync import ClockServer
from agents.config import PairConfig, RigConfig
from agents.receiver import LatestReceiver
from server.control.laws import FOLLOWER_SERVO, ArmReading, ControlMode, CouplingParams, compute_commands
from server.control.policy import Approach, FollowerLimits, PolicySettings, PolicyTrack, TakeoverDetector
from server.gravity import GravityModel, default_alpha, full_current_limit_a
from server.link_monitor import LinkMonitor

logger = logging.getLogger(__name__)


class PairRuntime:
    """One leader-follower pair: its settings, latest states and derived quantities."""

    def __init__(self, rig: RigConfig, cfg: PairConfig, counts: Counter, policy: PolicySettings | None = None) -> None:
        self.cfg = cfg
        self.name = cfg.name
        lead, foll = rig.arm(cfg.leader), rig.arm(cfg.follower)
        self.n = lead.n_joints
        l_models = [j.model for j in lead.bus.joints]
        f_models = [j.model for j in foll.bus.joints]
        l_servos = [j.servos for j in lead.bus.joints]
        f_servos = [j.servos for j in foll.bus.joints]
        self.leader_limit_a = full_current_limit_a(l_models, l_servos)
        self.follower_limit_a = full_current_limit_a(f_models, f_servos)
        self._params = CouplingParams(
            np.array(cfg.alpha if cfg.alpha is not None else default_alpha(l_models, f_models, l_servos, f_servos)),
            np.array(cfg.beta if cfg.beta is not None else [1.0] * self.n),
            self.leader_limit_a,
            self.follower_limit_a,
        )
        self.feedforward_enabled = cfg.feedforward
        self.gravity = (
            GravityModel(rig.resolve(foll.urdf), foll.joint_names, f_models, rig.coordinator.max_feedforward_a)
            if cfg.feedforward and foll.urdf
            else None
        )
        self.leader = LatestReceiver(wire.ArmState, cfg.leader, self.n, counts)
        self.follower = LatestReceiver(wire.ArmState, cfg.follower, foll.n_joints, counts)
        self.gate_a = np.zeros(self.n)
        self.feedforward_a = np.zeros(self.n)
        self.gated_off = True
        self.reason = "waiting for both arms"
        # -- policy source (server/control/policy.py) --
        self.policy_settings = policy or PolicySettings()
        self.source: wire.DriveSource = "teleop"
        self.track = PolicyTrack(FollowerLimits.of(foll), self.policy_settings)
        self.policy_decoder = wire.WireDecoder(wire.PolicyAction, foll.n_joints, counts)
        self.policy_guard = wire.SenderGuard()
        self.policy_leader_current_a = np.nan_to_num(
            self.leader_limit_a * self.policy_settings.leader_current_fraction, nan=0.0, posinf=0.0
        )
        self.leader_gravity: GravityModel | None = None
        """The leader's own gravity in policy source (its URDF): the mirror's low limit is on top of it
        (a Koch leader would sag otherwise), and so is the takeover's threshold."""
        if lead.urdf:
            try:
                self.leader_gravity = GravityModel(
                    rig.resolve(lead.urdf), lead.joint_names, l_models, rig.coordinator.max_feedforward_a
                )
            except Exception as exc:  # noqa: BLE001 - without it the mirror runs without gravity
                logger.warning("pair %s: no leader gravity model for the policy source: %s", cfg.name, exc)
        self.ramp_speed_rad_s = float(min(foll.ramp_speed_rad_s, foll.max_speed_rad_s))
        self.handback: Approach | None = None
        """After a policy handed back: the follower's teleop goal, ramped from where it was."""
        self.handback_pending = False
        self.takeover_detector = TakeoverDetector(
            self.policy_settings.takeover_fraction,
            self.policy_settings.takeover_hold_s,
            lead.joint_names,
            self.policy_settings.takeover_gap_rad,
        )
        self.intervention = False
        """The operator took over from the policy (teleop until the hand-back)."""
        self.takeover = ""
        self.policy_target: list[float] = []
        """The policy's newest target (kept during an intervention too: DAgger data)."""

    @property
    def alpha(self) -> np.ndarray:
        return self._params.alpha

    @alpha.setter
    def alpha(self, value: np.ndarray) -> None:
        self._params = dataclasses.replace(self._params, alpha=value)  # checked once, not per command

    @property
    def beta(self) -> np.ndarray:
        return self._params.beta

    @beta.setter
    def beta(self, value: np.ndarray) -> None:
        self._params = dataclasses.replace(self._params, beta=value)

    def params(self) -> CouplingParams:
        return self._params


class Coordinator:
    def __init__(self, rig: RigConfig, session: zenoh.Session, policy: PolicySettings | None = None) -> None:
        self.rig = rig
        self.session = session
        self.mode = ControlMode.parse(rig.coordinator.mode)
        self.feedforward = True
        self.stopped = False
        self.stale_s = rig.coordinator.stale_ms / 1e3
        self.counts: Counter = Counter()
        self.pairs = [PairRuntime(rig, p, self.counts, policy) for p in rig.pairs]
        self._by_arm: dict[str, tuple[PairRuntime, str]] = {}
        for pr in self.pairs:
            self._by_arm[pr.cfg.leader] = (pr, "leader")
            self._by_arm[pr.cfg.follower] = (pr, "follower")
        self.alive: dict[str, bool] = dict.fromkeys(rig.arms, False)
        self.latency_ms: dict[str, float] = {}
        self.seq = 0
        self.instance = wire.new_instance()
        self._lock = threading.RLock()
        self._cmd_stamps: list[float] = []
        self._control_decoder = wire.WireDecoder(wire.ControlRequest, None, self.counts)
        self._cmd_pubs = {a: delivery.sample_publisher(session, wire.key(rig.name, a, "command")) for a in rig.arms}
        self._status_pub = delivery.status_publisher(session, wire.key(rig.name, "coordinator", "status"))
        self._subs = [
            session.declare_subscriber(wire.key(rig.name, a, "state"), functools.partial(self._on_state, a))
            for a in rig.arms
        ]
        self._subs.append(session.declare_subscriber(wire.key(rig.name, "control"), self._on_control))
        self._subs += [
            session.declare_subscriber(
                wire.key(rig.name, pr.cfg.follower, "policy"), functools.partial(self._on_policy, pr)
            )
            for pr in self.pairs
        ]
        self._queryable = session.declare_queryable(wire.key(rig.name, "control"), self._on_query)
        self._live_sub = session.liveliness().declare_subscriber(
            wire.key(rig.name, "alive", "**"), self._on_liveliness, history=True
        )
        # This process's clock becomes the rig's reference; every other process estimates it.
        self._clock = ClockServer(session, rig.name, instance=self.instance)
        self.links = LinkMonitor(rig, session)
        """Delay, loss and holds per link; the delay-aware gate (server/link_monitor.py)."""
        self._token = session.liveliness().declare_token(wire.key(rig.name, "alive", "coordinator"))
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._errors_seen: set[str] = set()

    # -- inputs ---------------------------------------------------------------------------
    def _on_state(self, arm: str, sample: zenoh.Sample) -> None:
        try:
            self._take_state(arm, sample)
        except Exception as exc:  # noqa: BLE001 - no decoded message may break the subscriber
            self.counts["ArmState.unusable"] += 1
            self._note_error("state", exc)

    def _take_state(self, arm: str, sample: zenoh.Sample) -> None:
        pr, role = self._by_arm.get(arm, (None, ""))
        if pr is None:
            return  # an arm in no pair: nothing to compute from it
        slot = pr.leader if role == "leader" else pr.follower
        msg = slot.decode(sample.payload.to_bytes())  # outside the lock; agents/receiver.py
        with self._lock:
            taken = slot.take(msg)
            if taken is None:  # undecodable, wrong arm, or refused by sender instance and seq
                return
            self.links.on_state(taken, time.monotonic())
            if taken.latency_ns >= 0:
                self.latency_ms[arm] = taken.latency_ns / 1e6
            if self.rig.coordinator.rate_hz is None:
                if pr.source == "policy":  # both from the follower's tick: one new goal per tick, no beat
                    if role == "follower":
                        self._command(pr, "follower")
                        self._command(pr, "leader")
                else:
                    self._command(pr, "leader" if role == "follower" else "follower")

    def _on_policy(self, pr: PairRuntime, sample: zenoh.Sample) -> None:
        try:
            self._take_policy(pr, sample)
        except Exception as exc:  # noqa: BLE001 - no decoded message may break the subscriber
            self.counts["PolicyAction.unusable"] += 1
            self._note_error("policy action", exc)

    def _take_policy(self, pr: PairRuntime, sample: zenoh.Sample) -> None:
        """A policy's target for ``pr``'s follower: checked like every message, then also refused
        (and counted) when the pair is not in policy source, when it names another arm, when it is
        older than the policy deadman by its stamp, or by the start-pose guard."""
        msg = pr.policy_decoder.try_decode(sample.payload.to_bytes())  # outside the lock
        if msg is None:
            return
        now = time.monotonic()
        with self._lock:
            if msg.arm != pr.cfg.follower:
                self.counts["PolicyAction.wrong_arm"] += 1
                return
            if pr.source != "policy":
                if pr.intervention and not pr.policy_guard.check(msg, now):  # the policy runs on, unheard
                    pr.policy_target = list(msg.goal_position_rad)
                    return
                self.counts["PolicyAction.not_policy_source"] += 1
                return
            refused = pr.policy_guard.check(msg, now)
            if refused:
                self.counts[f"PolicyAction.{refused}"] += 1
                return
            if (rig_clock.now_ns() - msg.stamp_ns) / 1e9 > pr.policy_settings.timeout_s:
                self.counts["PolicyAction.late"] += 1
                return
            foll = pr.follower.msg
            if foll is None:
                self.counts["PolicyAction.no_state"] += 1
                return
            why = pr.track.offer(msg.goal_position_rad, msg.rate_hz, now, np.asarray(foll.q_rad, dtype=float))
            if why:
                self.counts[f"PolicyAction.{why}"] += 1
            else:
                pr.policy_target = list(msg.goal_position_rad)

    def _note_error(self, where: str, exc: Exception) -> None:
        """One log line per kind of error (a flood of the same bad input must not flood the log)."""
        what = f"{where}: {type(exc).__name__}: {exc}"
        if what not in self._errors_seen and len(self._errors_seen) < 100:
            self._errors_seen.add(what)
            logger.warning("refused an unusable %s", what)

    def _on_control(self, sample: zenoh.Sample) -> None:
        try:
            self._take_control(sample)
        except Exception as exc:  # noqa: BLE001
            self.counts["ControlRequest.unusable"] += 1
            self._note_error("control request", exc)

    def _take_control(self, sample: zenoh.Sample) -> None:
        msg = self._control_decoder.try_decode(sample.payload.to_bytes())
        if msg is None:
            return
        with self._lock:
            if msg.mode is not None:
                self.mode = ControlMode.parse(msg.mode)
            if msg.feedforward is not None:
                self.feedforward = msg.feedforward
            if msg.stop is not None:
                self.stopped = msg.stop
            for pr in self.pairs:
                if msg.pair not in (None, pr.name):
                    continue
                if msg.source is not None and (msg.source != pr.source or pr.intervention):
                    self._switch_source(pr, msg.source)
                if msg.takeover and pr.source == "policy":
                    self._take_over(pr, "the operator took over (a takeover request: UI button or key)")
                if msg.takeover_current_a is not None:
                    if len(msg.takeover_current_a) != pr.n:
                        self.counts["ControlRequest.joint_count"] += 1
                    else:
                        pr.takeover_detector.threshold_a = np.array(msg.takeover_current_a, dtype=float)
                for name in ("alpha", "beta"):
                    v = getattr(msg, name)
                    if v is None:
                        continue
                    if len(v) != pr.n:
                        self.counts["ControlRequest.joint_count"] += 1
                        continue
                    setattr(pr, name, np.array(v, dtype=float))

    def _switch_source(self, pr: PairRuntime, source: wire.DriveSource) -> None:
        """``teleop`` -> ``policy``: the follower holds until the policy's first target (start-pose
        guard); ``policy`` -> ``teleop``: the follower's goal ramps to the leader's."""
        logger.info("pair %s: %s -> %s", pr.name, pr.source, source)
        pr.source = source
        pr.track.reset()
        pr.policy_guard = wire.SenderGuard()
        pr.handback = None
        pr.handback_pending = source == "teleop"
        pr.intervention, pr.takeover = False, ""
        pr.takeover_detector.reset()

    def _take_over(self, pr: PairRuntime, why: str) -> None:
        """The operator takes the policy's follower over: teleop, no jump, marked as an intervention;
        the policy's actions are kept (not driven, not counted as rejected) until the hand-back."""
        logger.info("pair %s: takeover: %s", pr.name, why)
        guard = pr.policy_guard
        self._switch_source(pr, "teleop")
        pr.policy_guard = guard  # the same policy goes on sending
        pr.intervention, pr.takeover = True, why

    def _on_query(self, query: zenoh.Query) -> None:
        query.reply(query.key_expr, wire.encode(self.settings()))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            self.alive[name] = sample.kind == zenoh.SampleKind.PUT
            if sample.kind != zenoh.SampleKind.PUT and name in self._by_arm:
                pr, role = self._by_arm[name]  # the agent is gone: its restart may take over at once
                (pr.leader if role == "leader" else pr.follower).release()

    # -- the law ----------------------------------------------------------------------------
    def _why_not(self, pr: PairRuntime, now: float) -> str:
        if self.stopped:
            return "stopped"
        for slot, arm in ((pr.leader, pr.cfg.leader), (pr.follower, pr.cfg.follower)):
            if slot.msg is None:
                return f"no state from {arm} yet"
            conflict = slot.conflict(now)
            if conflict:
                return f"{arm} state: {conflict}"
            if not self.alive.get(arm, False):
                return f"{arm} lost (liveliness)"
            age = self._age_s(slot, now, rig_clock.now_ns())
            if age > self.stale_s:  # by arrival or by its own stamp: a backlog is stale too
                return f"{arm} state is {age * 1e3:.0f} ms old"
            if slot.msg.fault:
                return f"{arm}: {slot.msg.fault}"
        return ""

    @staticmethod
    def _age_s(slot: LatestReceiver[wire.ArmState], now: float, rig_now_ns: int) -> float:
        """Age of a slot's newest state: since it arrived, or since its stamp (rig time) if that is older."""
        assert slot.msg is not None
        return max(now - slot.t_rx, (rig_now_ns - slot.msg.stamp_ns) / 1e9)

    def _command(self, pr: PairRuntime, target: str) -> None:
        """Compute and publish the command of ``target`` ("leader" or "follower") of ``pr``; if the
        computation fails or is not finite (absurd but valid-looking states), gate the pair off.
        (No ``np.errstate`` around it, a third of a law's cost: numpy only warns of an overflow, once
        per place, and the command's finiteness check holds the pair.)"""
        try:
            self._command_or_hold(pr, target, "")
        except Exception as exc:  # noqa: BLE001 - never let a state kill the callback: hold instead
            self.counts["Coordinator.command_error"] += 1
            self._command_or_hold(pr, target, f"command not computable ({type(exc).__name__}: {exc})")

    def _command_or_hold(self, pr: PairRuntime, target: str, forced: str) -> None:
        now = time.monotonic()
        why = forced or self._why_not(pr, now)
        arm = pr.cfg.leader if target == "leader" else pr.cfg.follower
        if why:
            pr.gated_off, pr.reason = True, why
            pr.gate_a[:] = 0.0
            if pr.source == "policy":  # after the hold the path starts again from the follower's pose
                pr.track.interrupt()
                pr.takeover_detector.reset()  # and the leader catches up again: not a hand
            elif pr.handback is not None:  # a hand-back ramp starts again from where the hold left it
                pr.handback, pr.handback_pending = None, True
            self._publish_hold(pr, target, arm)
            return
        if pr.source == "policy" and pr.leader.msg is not None and pr.follower.msg is not None:
            lq = np.asarray(pr.leader.msg.q_rad)
            gap = pr.beta * lq - np.asarray(pr.follower.msg.q_rad)
            took = pr.takeover_detector.check(
                np.asarray(pr.leader.msg.current_a), self._mirror_limit_a(pr, lq), now, gap
            )
            if took:
                self._take_over(pr, took)
        if pr.source == "policy":
            self._policy_command(pr, target, arm, now)
            return
        lead, foll = pr.leader.msg, pr.follower.msg
        if lead is None or foll is None:  # not reached: _why_not gates on both states
            raise RuntimeError("no state to compute the command from")
        source = foll if target == "leader" else lead
        leader = ArmReading(*np.array((lead.q_rad, lead.dq_rad_s, lead.current_a)))  # one array: rows are views
        follower = ArmReading(*np.array((foll.q_rad, foll.dq_rad_s, foll.current_a)))
        ff = np.zeros(pr.n)
        if self.feedforward and pr.feedforward_enabled and pr.gravity is not None:
            ff = pr.gravity.current_a(follower.q_rad)
        pr.feedforward_a = ff
        l_cmd, f_cmd = compute_commands(self.mode, leader, follower, pr.params(), ff)
        if target == "leader":  # once per leader command: the gate filter runs at the pair's rate
            l_cmd = self.links.shape_leader(self.mode, pr.cfg, pr.n, pr.leader_limit_a, l_cmd)
        # Hold the follower while the leader's servos are still switching to what this law needs.
        required = self.mode.leader_servo
        leader_ready = all(map(required.__eq__, lead.servo))
        cmd = l_cmd if target == "leader" else f_cmd
        goal_q, goal_i = cmd.goal_position_rad.tolist(), cmd.goal_current_a.tolist()
        self._check_computed(target, goal_q, goal_i)
        if target == "leader":
            pr.gate_a = np.abs(pr.alpha * (follower.current_a - ff))
        elif pr.handback_pending or pr.handback is not None:  # a policy handed back: no jump to the leader
            if pr.handback_pending:
                pr.handback = Approach(np.array(foll.goal_position_rad), pr.ramp_speed_rad_s, now)
                pr.handback_pending = False
            assert pr.handback is not None
            goal_q = pr.handback.step(np.array(goal_q), now).tolist()
            if pr.handback.done:
                pr.handback = None
        pr.gated_off, pr.reason = False, "" if leader_ready else "leader switching mode"
        self._publish(
            arm,
            wire.ArmCommand(
                seq=self._next_seq(),
                stamp_ns=rig_clock.now_ns(),
                instance=self.instance,
                arm=arm,
                servo=cmd.servo,
                goal_position_rad=goal_q,
                goal_current_a=goal_i,
                source_stamp_ns=source.stamp_ns,
                hold=(target == "follower" and not leader_ready),
            ),
        )

    def _publish_hold(self, pr: PairRuntime, target: str, arm: str) -> None:
        """The hold command of ``target``: the follower holds where it is, the leader's gate closes."""
        own = (pr.leader if target == "leader" else pr.follower).msg
        q = own.q_rad if own is not None else [0.0] * pr.n
        self._publish(
            arm,
            wire.ArmCommand(
                seq=self._next_seq(),
                stamp_ns=rig_clock.now_ns(),
                instance=self.instance,
                arm=arm,
                servo=(self.mode.leader_servo if target == "leader" and pr.source == "teleop" else FOLLOWER_SERVO),
                goal_position_rad=list(q),
                goal_current_a=[0.0] * pr.n,
                hold=True,
            ),
        )

    def _policy_command(self, pr: PairRuntime, target: str, arm: str, now: float) -> None:
        """Policy source: the follower's goal from the policy's path (or its hold: no action yet, the
        policy deadman, a refused start), the leader's the follower's position with a low limit."""
        lead, foll = pr.leader.msg, pr.follower.msg
        if lead is None or foll is None:  # not reached: _why_not gates on both states
            raise RuntimeError("no state to compute the command from")
        pr.gated_off = False
        if target == "follower":
            goal, why = pr.track.goal(now, np.asarray(foll.q_rad, dtype=float))
            pr.reason = why
            if goal is None:
                self._publish_hold(pr, target, arm)
                return
            goal_q, goal_i = goal.tolist(), pr.follower_limit_a.tolist()
            servo: wire.ServoIntent = FOLLOWER_SERVO
            source_stamp = -1  # from no peer state: the agent judges its age by its own stamp
        else:
            if self.feedforward and pr.feedforward_enabled and pr.gravity is not None:
                pr.feedforward_a = pr.gravity.current_a(np.array(foll.q_rad))
            else:
                pr.feedforward_a = np.zeros(pr.n)
            goal_q = (np.array(foll.q_rad) / pr.beta).tolist()
            limit = self._mirror_limit_a(pr, np.asarray(lead.q_rad))
            goal_i = limit.tolist()
            pr.gate_a = limit
            servo, source_stamp = "position", foll.stamp_ns
        self._check_computed(target, goal_q, goal_i)
        self._publish(
            arm,
            wire.ArmCommand(
                seq=self._next_seq(),
                stamp_ns=rig_clock.now_ns(),
                instance=self.instance,
                arm=arm,
                servo=servo,
                goal_position_rad=goal_q,
                goal_current_a=goal_i,
                source_stamp_ns=source_stamp,
            ),
        )

    @staticmethod
    def _mirror_limit_a(pr: PairRuntime, q_rad: np.ndarray) -> np.ndarray:
        """The leader's current limit in policy source at ``q_rad``: its low limit plus the current
        its servos need against gravity there (a leader URDF's), at most its full limit."""
        limit = pr.policy_leader_current_a
        if pr.leader_gravity is not None:
            limit = limit + np.abs(pr.leader_gravity.current_a(q_rad))
        return np.minimum(limit, pr.leader_limit_a)

    @staticmethod
    def _check_computed(target: str, goal_q: list[float], goal_i: list[float]) -> None:
        """A computed command within the wire's bounds (finite is not enough: a receiver refuses
        a goal beyond a million radians); lists: a few joints check faster than an array."""
        if not (wire.within(goal_q, wire.RAD_MAX) and wire.within(goal_i, wire.AMP_MAX)):
            raise ValueError(
                f"the {target}'s command is not finite or beyond the wire's bounds (states far out of range?)"
            )

    def _next_seq(self) -> int:
        self.seq += 1
        return self.seq

    def _publish(self, arm: str, cmd: wire.ArmCommand) -> None:
        self._cmd_pubs[arm].put(wire.encode(cmd))
        self._cmd_stamps.append(time.monotonic())

    # -- outputs ------------------------------------------------------------------------------
    def settings(self) -> wire.ControlSettings:
        with self._lock:
            return wire.ControlSettings(
                seq=self.seq,
                stamp_ns=rig_clock.now_ns(),
                instance=self.instance,
                rig=self.rig.name,
                mode=self.mode.value,
                feedforward=self.feedforward,
                stopped=self.stopped,
                pairs=[
                    wire.PairSettings(
                        name=p.name,
                        leader=p.cfg.leader,
                        follower=p.cfg.follower,
                        alpha=p.alpha.tolist(),
                        beta=p.beta.tolist(),
                        source=p.source,
                    )
                    for p in self.pairs
                ],
            )

    def status(self) -> wire.CoordinatorStatus:
        now, rig_now = time.monotonic(), rig_clock.now_ns()
        with self._lock:
            stamps = self._cmd_stamps = [t for t in self._cmd_stamps if now - t < 1.0]
            ages = {}
            clock_offset_ms = {"coordinator": rig_clock.CLOCK.wall_offset_ns() / 1e6}
            clock_rtt_ms = {}
            for pr in self.pairs:
                for arm, slot in ((pr.cfg.leader, pr.leader), (pr.cfg.follower, pr.follower)):
                    ages[arm] = self._age_s(slot, now, rig_now) * 1e3 if slot.msg is not None else -1.0
                    if slot.msg is not None:
                        clock_offset_ms[arm] = slot.msg.clock_offset_ns / 1e6
                        clock_rtt_ms[arm] = slot.msg.clock_rtt_ns / 1e6 if slot.msg.clock_rtt_ns >= 0 else -1.0
            faults = [f"{pr.name}: {pr.reason}" for pr in self.pairs if pr.gated_off and pr.reason]
            faults += [
                f"{pr.name}: {pr.gravity.last_fault}"
                for pr in self.pairs
                if pr.gravity is not None and pr.gravity.last_fault
            ]
            return wire.CoordinatorStatus(
                seq=self.seq,
                stamp_ns=rig_clock.now_ns(),
                instance=self.instance,
                rig=self.rig.name,
                mode=self.mode.value,
                feedforward=self.feedforward,
                stopped=self.stopped,
                pairs=[
                    wire.PairStatus(
                        name=p.name,
                        gate_a=p.gate_a.tolist(),
                        feedforward_a=p.feedforward_a.tolist(),
                        follower_current_a=list(p.follower.msg.current_a) if p.follower.msg else [0.0] * p.n,
                        leader_current_a=list(p.leader.msg.current_a) if p.leader.msg else [0.0] * p.n,
                        gated_off=p.gated_off,
                        reason=p.reason,
                        source=p.source,
                        policy=p.track.describe(now) if p.source == "policy" else "",
                        intervention=p.intervention,
                        takeover=p.takeover,
                        policy_action_rad=list(p.policy_target),
                    )
                    for p in self.pairs
                ],
                rate_hz=float(len(stamps)),
                state_age_ms=ages,
                latency_ms=dict(self.latency_ms),
                rejected=dict(self.counts),
                alive=dict(self.alive),
                faults=faults,
                clock_offset_ms=clock_offset_ms,
                clock_rtt_ms=clock_rtt_ms,
                links=self.links.links(now, clock_offset_ms),
                delay_ms=self.links.delays_ms(),
                warnings=self.links.warnings(self.mode),
            )

    # -- threads ---------------------------------------------------------------------------------
    def start(self) -> Coordinator:
        self._threads.append(threading.Thread(target=self._status_loop, name="status", daemon=True))
        rate_hz = self.rig.coordinator.rate_hz
        if rate_hz is not None:
            self._threads.append(
                threading.Thread(target=self._fixed_rate_loop, args=(rate_hz,), name="law", daemon=True)
            )
        for t in self._threads:
            t.start()
        return self

    def _status_loop(self) -> None:
        period = 1.0 / self.rig.coordinator.status_rate_hz
        while not self._stop.wait(period):
            try:
                self._status_pub.put(wire.encode(self.status()))
                with self._lock:  # a pair whose states stopped arriving must still be gated off
                    now = time.monotonic()
                    for pr in self.pairs:
                        if self._why_not(pr, now) and not pr.gated_off:
                            self._command(pr, "leader")
                            self._command(pr, "follower")
            except Exception as exc:  # noqa: BLE001 - the stale-gating loop must outlive any glitch
                self.counts["Coordinator.status_error"] += 1
                logger.error("status loop: %s: %s", type(exc).__name__, exc)

    def _fixed_rate_loop(self, rate_hz: float) -> None:
        from agents.rate import RateLimiter

        rate = RateLimiter(rate_hz)
        while not self._stop.is_set():
            with self._lock:
                for pr in self.pairs:
                    self._command(pr, "leader")
                    self._command(pr, "follower")
            rate.sleep()

    def close(self) -> None:
        """Stop the threads, undeclare everything; idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        for sub in self._subs:
            sub.undeclare()
        self._queryable.undeclare()
        self._clock.close()
        self._live_sub.undeclare()
        self._token.undeclare()
