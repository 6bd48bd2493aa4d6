"""What the UI knows about a rig: Zenoh subscriptions into a thread-safe latest-value store.

The UI is its own process and only listens (plus the puts of its controls): the
agents' states, the coordinator's status, the emulated worlds and the
liveliness tokens ``igbt/<rig>/alive/**``. Callbacks run on Zenoh's threads and
only store the latest message under a lock; a sampler thread appends to the
rolling trace buffers (:class:`TraceBuffer`, 30 s at 50 Hz for the UI's window choices) so the
traces have one shared time axis whatever rate each sender has.

Nothing here ever blocks a sender: Zenoh delivers to the UI like to any other
subscriber, and a slow browser only delays the UI's own threads.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from functools import partial

import numpy as np
import zenoh

from agents import messages as wire
from agents.config import RigConfig
from agents.receiver import LatestReceiver

TRACE_FIELDS = ("leader_current_a", "follower_current_a", "feedforward_a", "gate_a", "leader_q_rad", "follower_q_rad")
"""Per joint of a pair, what :class:`TraceBuffer` records each sample."""


class TraceBuffer:
    """A ring buffer of ``len(TRACE_FIELDS)`` x ``n_joints`` values per sample, with time stamps."""

    def __init__(self, n_joints: int, window_s: float = 10.0, rate_hz: float = 50.0) -> None:
        self.n_joints = n_joints
        self.capacity = max(2, round(window_s * rate_hz) + 1)
        self.window_s = window_s
        self._t = np.zeros(self.capacity)
        self._v = np.zeros((self.capacity, len(TRACE_FIELDS), n_joints))
        self._next = 0
        self._size = 0
        self.appended = 0
        """Samples appended so far (never wraps; tests and the UI use it to see progress)."""

    def append(self, t_s: float, values: np.ndarray) -> None:
        """Add one sample; ``values`` has shape (len(TRACE_FIELDS), n_joints)."""
        self._t[self._next] = t_s
        self._v[self._next] = values
        self._next = (self._next + 1) % self.capacity
        self._size = min(self._size + 1, self.capacity)
        self.appended += 1

    def snapshot(self, joint: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Times (oldest first) and each field's values of one joint, within the window."""
        idx = (np.arange(self._size) + self._next - self._size) % self.capacity
        t = self._t[idx]
        if t.size:
            keep = t >= t[-1] - self.window_s
            idx, t = idx[keep], t[keep]
        return t.copy(), {name: self._v[idx, k, joint].copy() for k, name in enumerate(TRACE_FIELDS)}


@dataclass
class LatestStore:
    """The newest accepted message of each kind; read under :attr:`lock`."""

    states: dict[str, wire.ArmState] = field(default_factory=dict)
    state_rx_s: dict[str, float] = field(default_factory=dict)
    """Per arm: ``time.monotonic()`` when its newest state arrived."""
    worlds: dict[str, wire.SimWorldState] = field(default_factory=dict)
    status: wire.CoordinatorStatus | None = None
    status_rx_s: float = 0.0
    alive: dict[str, bool] = field(default_factory=dict)
    """Per process name (``leader``, ``coordinator``, ``ui``, ...): its liveliness token is present."""
    rejected: Counter = field(default_factory=Counter)
    """Messages the UI itself rejected, by ``<Message>.<reason>``."""


class Telemetry:
    """Subscribe to one rig over an open Zenoh session; :meth:`close` undeclares everything."""

    def __init__(
        self, rig: RigConfig, session: zenoh.Session, *, window_s: float = 30.0, trace_rate_hz: float = 50.0
    ) -> None:
        self.rig = rig
        self.session = session
        self.lock = threading.Lock()
        self.store = LatestStore(alive=dict.fromkeys((*rig.arms, "coordinator"), False))
        self.traces = {p.name: TraceBuffer(rig.arm(p.leader).n_joints, window_s, trace_rate_hz) for p in rig.pairs}
        self.trace_rate_hz = trace_rate_hz
        self.t0 = time.monotonic()
        c = self.store.rejected
        self._states = {a: LatestReceiver(wire.ArmState, a, rig.arm(a).n_joints, c) for a in rig.arms}
        self._world_dec = {a: wire.WireDecoder(wire.SimWorldState, None, c) for a in rig.arms}
        self._status_dec = wire.WireDecoder(wire.CoordinatorStatus, None, c)
        name = rig.name
        self._subs = [
            session.declare_subscriber(wire.key(name, a, "state"), partial(self._on_state, a)) for a in rig.arms
        ]
        self._subs += [
            session.declare_subscriber(wire.key(name, a, "sim", "world"), partial(self._on_world, a)) for a in rig.arms
        ]
        self._subs.append(session.declare_subscriber(wire.key(name, "coordinator", "status"), self._on_status))
        self._subs.append(
            session.liveliness().declare_subscriber(wire.key(name, "alive", "**"), self._on_alive, history=True)
        )
        self._stop = threading.Event()
        self._sampler = threading.Thread(target=self._sample_loop, name="ui-traces", daemon=True)
        self._sampler.start()

    # -- Zenoh callbacks (keep them short: store and return) ---------------------------------
    def _on_state(self, arm: str, sample: zenoh.Sample) -> None:
        receiver = self._states[arm]
        msg = receiver.decode(sample.payload.to_bytes())
        with self.lock:
            taken = receiver.take(msg)  # for this arm, by instance and seq (agents/receiver.py)
            if taken is not None:
                self.store.states[arm] = taken
                self.store.state_rx_s[arm] = receiver.t_rx

    def _on_world(self, arm: str, sample: zenoh.Sample) -> None:
        msg = self._world_dec[arm].try_decode(sample.payload.to_bytes())
        if msg is not None and msg.arm == arm:
            with self.lock:
                self.store.worlds[arm] = msg

    def _on_status(self, sample: zenoh.Sample) -> None:
        msg = self._status_dec.try_decode(sample.payload.to_bytes())
        if msg is not None:
            with self.lock:
                self.store.status = msg
                self.store.status_rx_s = time.monotonic()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self.lock:
            self.store.alive[name] = sample.kind == zenoh.SampleKind.PUT
            if sample.kind != zenoh.SampleKind.PUT and name in self._states:
                self._states[name].release()  # the agent is gone: its restart is shown at once

    # -- reading --------------------------------------------------------------------------------
    def state(self, arm: str) -> wire.ArmState | None:
        with self.lock:
            return self.store.states.get(arm)

    def world(self, arm: str) -> wire.SimWorldState | None:
        with self.lock:
            return self.store.worlds.get(arm)

    def status(self) -> wire.CoordinatorStatus | None:
        with self.lock:
            return self.store.status

    def alive(self) -> dict[str, bool]:
        with self.lock:
            return dict(self.store.alive)

    def rejected(self) -> dict[str, int]:
        with self.lock:
            return dict(self.store.rejected)

    def state_age_s(self, arm: str) -> float | None:
        with self.lock:
            t = self.store.state_rx_s.get(arm)
        return None if t is None else time.monotonic() - t

    def snapshot(self, pair: str, joint: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        with self.lock:
            return self.traces[pair].snapshot(joint)

    # -- the trace sampler ----------------------------------------------------------------------
    def sample_once(self, now_s: float | None = None) -> None:
        """Append one sample per pair from the latest values (what the sampler thread does)."""
        t = (time.monotonic() if now_s is None else now_s) - self.t0
        with self.lock:
            st = self.store.status
            by_name = {p.name: p for p in st.pairs} if st is not None else {}
            for pair in self.rig.pairs:
                lead, foll = self.store.states.get(pair.leader), self.store.states.get(pair.follower)
                if lead is None and foll is None and pair.name not in by_name:
                    continue
                buf = self.traces[pair.name]
                n = buf.n_joints
                ps = by_name.get(pair.name)
                zeros = [0.0] * n
                row = np.array(
                    [
                        lead.current_a if lead is not None else zeros,
                        foll.current_a if foll is not None else zeros,
                        ps.feedforward_a if ps is not None and len(ps.feedforward_a) == n else zeros,
                        ps.gate_a if ps is not None and len(ps.gate_a) == n else zeros,
                        lead.q_rad if lead is not None else zeros,
                        foll.q_rad if foll is not None else zeros,
                    ],
                    dtype=float,
                )
                buf.append(t, row)

    def _sample_loop(self) -> None:
        period = 1.0 / self.trace_rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            self.sample_once()
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind (suspended, overloaded): do not catch up in a burst
                next_t = time.monotonic()
                delay = 0.0
            self._stop.wait(max(delay, 0.0))

    def close(self) -> None:
        self._stop.set()
        self._sampler.join(timeout=2.0)
        for s in self._subs:
            try:
                s.undeclare()
            except zenoh.ZError:
                pass
        self._subs.clear()
