"""A thin Zenoh client of a running igbt rig: the latest state of some arms and the coordinator's status.

No LeRobot here: the Robot and the Teleoperator of this plugin wrap it. It only listens. The rig's
own processes (agents, coordinator) run the IGBT law at the rig's rate; this client samples what
they publish whenever LeRobot's loop asks, at LeRobot's fps. Every message is decoded by the
product's own wire module, agents/messages.py (docs/protocol.md), so a message this client takes is
one the coordinator would take too.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh

from agents import resources
from agents.config import RigConfig, load_rig
from agents.messages import (
    ArmState,
    ClockReply,
    ControlRequest,
    CoordinatorStatus,
    PolicyAction,
    WireDecoder,
    encode,
    key,
    new_instance,
)

STATUS = "/status"
"""The status subscription's name among the arms' (an arm's name has no slash: it is a key chunk)."""


class RigStateError(RuntimeError):
    """The rig's state is missing or too old to act on (an agent or the coordinator is down)."""


def rig_from(config: str) -> RigConfig:
    """A rig config from a shipped rig's name (``koch``) or a TOML path."""
    path = Path(config)
    if path.suffix == ".toml" or path.exists():
        return load_rig(path)
    return load_rig(resources.shipped_config(config))


@dataclass(frozen=True)
class Joint:
    """One joint as LeRobot names it: ``<joint>`` on a one-arm side, ``<pair>_<joint>`` on several.

    ``<joint>`` is the follower's joint name on both sides, so that igbt_leader's actions and
    igbt_follower's features are the same keys; ``beta`` is the pair's position scale of the
    joint (follower = beta * leader)."""

    feature: str
    arm: str
    index: int
    beta: float = 1.0


def side_joints(rig: RigConfig, side: str, arms: list[str]) -> list[Joint]:
    """The joints of the chosen arms of one side (``leader`` or ``follower``) of the rig's pairs.

    ``arms`` empty: every pair's arm of that side, in the pairs' order. With several arms each
    feature is prefixed with its pair's name (ALOHA: ``left_waist``, ``right_waist``), the same on
    both sides and the same as the product's own recorder (server/recording/features.py).
    """
    of_side = {getattr(p, side): p for p in rig.pairs}
    chosen = list(dict.fromkeys(arms)) or list(of_side)
    for arm in chosen:
        if arm not in of_side:
            raise ValueError(f"rig {rig.name} has no {side} arm {arm!r}; its {side} arms are {', '.join(of_side)}")
    prefix = len(chosen) > 1
    out = []
    for arm in chosen:
        pair = of_side[arm]
        names = rig.arms[pair.follower].joint_names
        beta = list(pair.beta) if pair.beta is not None else [1.0] * len(names)
        out += [
            Joint(f"{pair.name}_{name}" if prefix else name, arm, i, float(beta[i])) for i, name in enumerate(names)
        ]
    return out


def pair_of(rig: RigConfig, arm: str) -> str:
    """The name of the pair the arm belongs to."""
    for p in rig.pairs:
        if arm in (p.leader, p.follower):
            return p.name
    raise ValueError(f"arm {arm!r} is in no pair of rig {rig.name}")


class RigClient:
    """Subscribes to ``igbt/<rig>/<arm>/state`` of the given arms and ``igbt/<rig>/coordinator/status``.

    Each subscription is a one-sample ring channel that the client drains whenever it is asked
    (no callbacks): zenoh-python runs a Python callback in a thread of its own, which keeps the
    interpreter from exiting while the session is open, so a LeRobot CLI that failed after
    connecting one device hung at exit instead of reporting the error. A message's arrival time is
    the time of the first poll that saw it (LeRobot polls at its fps).
    """

    def __init__(self, rig: RigConfig, endpoint: str, arms: list[str]) -> None:
        self.rig = rig
        self.endpoint = endpoint
        self.arms = list(dict.fromkeys(arms))
        self._lock = threading.Lock()  # LeRobot may read the robot and the teleoperator from two threads
        self._states: dict[str, tuple[ArmState, float]] = {}
        self._status: tuple[CoordinatorStatus, float] | None = None
        self._session: zenoh.Session | None = None
        self._subs: dict[str, tuple[zenoh.Subscriber, WireDecoder]] = {}
        self._pubs: dict[str, zenoh.Publisher] = {}
        self.instance = new_instance()
        self._seq = 0
        self._clock_offset_ns: int | None = None
        """Rig time minus this machine's monotonic clock (one clock exchange at open; None: none
        answered, stamps are the wall clock, right on the coordinator's machine)."""

    @property
    def is_open(self) -> bool:
        return self._session is not None

    def open(self, timeout_s: float) -> None:
        """Connect to the rig's router and wait until every arm and the coordinator have published."""
        conf = zenoh.Config.from_json5(json.dumps({"mode": "client", "connect": {"endpoints": [self.endpoint]}}))
        self._session = session = zenoh.open(conf)
        for arm in self.arms:
            decoder = WireDecoder(ArmState, n_joints=len(self.rig.arms[arm].joint_names))
            sub = session.declare_subscriber(key(self.rig.name, arm, "state"), zenoh.handlers.RingChannel(1))
            self._subs[arm] = (sub, decoder)
        sub = session.declare_subscriber(key(self.rig.name, "coordinator", "status"), zenoh.handlers.RingChannel(1))
        self._subs[STATUS] = (sub, WireDecoder(CoordinatorStatus))
        self._sync_clock(min(2.0, timeout_s))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._poll()
            with self._lock:
                if self._status is not None and all(a in self._states for a in self.arms):
                    return
            time.sleep(0.02)
        with self._lock:
            missing = [a for a in self.arms if a not in self._states] + (
                ["coordinator"] if self._status is None else []
            )
        self.close()
        raise RigStateError(
            f"no state from {', '.join(missing)} of rig {self.rig.name} at {self.endpoint} within {timeout_s:g} s: "
            f"is the rig running (`igbt demo --config {self.rig.name}`, or its router, coordinator and agents)?"
        )

    def _sync_clock(self, timeout_s: float) -> None:
        """One exchange with the coordinator's clock (docs/protocol.md, "Rig time"), NTP style; a
        blocking query, no callback (see the class docstring)."""
        assert self._session is not None
        decoder = WireDecoder(ClockReply)
        best: tuple[int, int] | None = None  # (round trip, offset)
        for _ in range(3):
            t0 = time.monotonic_ns()
            try:
                replies = list(self._session.get(key(self.rig.name, "clock"), timeout=timeout_s))
            except Exception:  # noqa: BLE001 - no answer: stamps stay the wall clock
                return
            t3 = time.monotonic_ns()
            for r in replies:
                if r.ok is None:
                    continue
                msg = decoder.try_decode(r.ok.payload.to_bytes())
                if msg is None:
                    continue
                rtt = (t3 - t0) - (msg.transmit_ns - msg.receive_ns)
                offset = ((msg.receive_ns - t0) + (msg.transmit_ns - t3)) // 2
                if best is None or rtt < best[0]:
                    best = (rtt, offset)
        if best is not None:
            self._clock_offset_ns = best[1]

    def rig_now_ns(self) -> int:
        """This machine's estimate of rig time (the coordinator's clock)."""
        if self._clock_offset_ns is None:
            return time.time_ns()
        return time.monotonic_ns() + self._clock_offset_ns

    def _put(self, name: str, payload: bytes, *, reliable: bool) -> None:
        if self._session is None:
            raise RuntimeError("the rig client is not open")
        pub = self._pubs.get(name)
        if pub is None:
            if reliable:  # as agents/delivery.py publishes requests and samples
                pub = self._session.declare_publisher(
                    name,
                    reliability=zenoh.Reliability.RELIABLE,
                    congestion_control=zenoh.CongestionControl.BLOCK,
                    priority=zenoh.Priority.INTERACTIVE_HIGH,
                    express=True,
                )
            else:
                pub = self._session.declare_publisher(
                    name,
                    reliability=zenoh.Reliability.BEST_EFFORT,
                    congestion_control=zenoh.CongestionControl.DROP,
                    priority=zenoh.Priority.REAL_TIME,
                    express=True,
                )
            self._pubs[name] = pub
        pub.put(payload)

    def _next_seq(self) -> int:
        self._seq += 1
        return self._seq

    def control(self, **fields) -> None:
        """Put a ControlRequest on ``igbt/<rig>/control`` (e.g. ``pair=..., source="policy"``)."""
        msg = ControlRequest(seq=self._next_seq(), stamp_ns=self.rig_now_ns(), instance=self.instance, **fields)
        self._put(key(self.rig.name, "control"), encode(msg), reliable=True)

    def act(self, arm: str, target_rad: list[float], rate_hz: float) -> None:
        """Publish a PolicyAction for the follower ``arm``."""
        msg = PolicyAction(
            seq=self._next_seq(),
            stamp_ns=self.rig_now_ns(),
            instance=self.instance,
            arm=arm,
            goal_position_rad=target_rad,
            rate_hz=rate_hz,
        )
        self._put(key(self.rig.name, arm, "policy"), encode(msg), reliable=False)

    def sources(self) -> dict[str, str]:
        """Per pair: what drives its follower now, by the coordinator's newest status."""
        self._poll()
        with self._lock:
            status = self._status
        return {p.name: p.source for p in status[0].pairs} if status is not None else {}

    def wait_source(self, pairs: list[str], source: str, timeout_s: float) -> bool:
        """Wait until the coordinator reports every pair of ``pairs`` in ``source``."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = self.sources()
            if all(got.get(p) == source for p in pairs):
                return True
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)

    def close(self) -> None:
        for sub, _ in self._subs.values():
            sub.undeclare()
        self._subs.clear()
        for pub in self._pubs.values():
            pub.undeclare()
        self._pubs.clear()
        if self._session is not None:
            self._session.close()
            self._session = None

    def _poll(self) -> None:
        """Take what arrived since the last poll: the newest usable message of each subscription."""
        now = time.monotonic()
        with self._lock:
            for name, (sub, decoder) in self._subs.items():
                sample = sub.try_recv()
                if sample is None:
                    continue
                msg = decoder.try_decode(sample.payload.to_bytes())  # counts and drops what is unusable
                if name == STATUS:
                    if isinstance(msg, CoordinatorStatus) and msg.rig == self.rig.name:
                        self._status = (msg, now)
                elif isinstance(msg, ArmState) and msg.arm == name:
                    self._states[name] = (msg, now)

    def state(self, arm: str, max_age_s: float) -> ArmState:
        """The arm's newest state; :class:`RigStateError` when there is none newer than ``max_age_s``."""
        self._poll()
        with self._lock:
            got = self._states.get(arm)
        if got is None:
            raise RigStateError(f"no state from arm {arm} of rig {self.rig.name} yet")
        msg, arrived = got
        age = time.monotonic() - arrived
        if age > max_age_s:
            raise RigStateError(
                f"the state of arm {arm} of rig {self.rig.name} is {age * 1e3:.0f} ms old "
                f"(max_state_age_s = {max_age_s:g}): its agent or the link to {self.endpoint} is down"
            )
        return msg

    def not_following(self, pairs: dict[str, str]) -> str:
        """Why the given arms (arm -> its pair's name) are not being driven yet; "" when they are.

        An arm's agent that holds (start-up, deadman, fault, stop) or a pair the coordinator gated
        off (stale state, a mode switch under way) is not following.
        """
        self._poll()
        with self._lock:
            states = {a: self._states.get(a) for a in pairs}
            status = self._status
        for arm, got in states.items():
            if got is None:
                return f"no state from arm {arm} yet"
            if got[0].fault:
                return f"arm {arm} has a fault: {got[0].fault}"
        if status is None:
            return "no status from the coordinator yet"
        by_name = {p.name: p for p in status[0].pairs}
        for pair in pairs.values():  # before the arms' holds: the coordinator says why it asked for them
            ps = by_name.get(pair)
            if ps is None:
                return f"the coordinator's status has no pair {pair}"
            if ps.gated_off or ps.reason:
                return f"pair {pair} is held by the coordinator: {ps.reason or 'gated off'}"
        for arm, got in states.items():
            assert got is not None
            if got[0].holding:
                return f"arm {arm} holds: {got[0].hold_reason or 'no reason given'}"
        return ""

    def wait_following(self, pairs: dict[str, str], timeout_s: float) -> None:
        """Wait until :meth:`not_following` is empty; :class:`RigStateError` with the reason after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while (why := self.not_following(pairs)) and time.monotonic() < deadline:
            time.sleep(0.02)
        if why:
            raise RigStateError(
                f"rig {self.rig.name} is up but its follower is not following after {timeout_s:g} s: {why} "
                "(see the rig's UI or `igbt status`; start the rig's control there, or raise connect_timeout_s)"
            )

    def status(self, max_age_s: float) -> CoordinatorStatus:
        """The coordinator's newest status; :class:`RigStateError` when it is older than ``max_age_s``."""
        self._poll()
        with self._lock:
            got = self._status
        if got is None:
            raise RigStateError(f"no status from the coordinator of rig {self.rig.name} yet")
        msg, arrived = got
        age = time.monotonic() - arrived
        if age > max_age_s:
            raise RigStateError(
                f"the coordinator status of rig {self.rig.name} is {age * 1e3:.0f} ms old "
                f"(max_state_age_s = {max_age_s:g}): the coordinator or the link to {self.endpoint} is down"
            )
        return msg
