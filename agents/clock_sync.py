"""The in-band clock exchange over Zenoh: the coordinator answers, every other process estimates.

``igbt/<rig>/clock`` is a queryable of the coordinator (:class:`ClockServer`). A query (payload
empty or a :class:`agents.messages.ClockRequest`) gets a :class:`agents.messages.ClockReply` with
the coordinator's rig time at receipt and at reply. :class:`ClockClient` asks about 10 times a
second from a background thread, turns each exchange into a
:class:`agents.rig_clock.ClockSample` (offset and round trip, NTP style) and feeds
:class:`agents.rig_clock.ClockEstimator`, whose best sample sets the process's
:class:`agents.rig_clock.RigClock`. A reply from a new coordinator instance (a restart: a new
timebase) resets the estimator. Without a coordinator the queries go unanswered and the clock
keeps its last estimate (or the wall clock, before the first one).

The queries travel at Zenoh's real-time priority, express, with no consolidation (a reply is
handed over the moment it arrives, not held until the query ends), so the round trip measured is
the link's; the min-RTT filter takes care of the rest.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter

import zenoh

from agents import messages as wire
from agents.rig_clock import CLOCK, ClockEstimator, ClockSample, RigClock

logger = logging.getLogger(__name__)

PERIOD_S = 0.1
"""Time between two queries."""
TIMEOUT_S = 1.0
"""A query unanswered this long counts as lost (its late reply, if any, is ignored)."""
FIRST_S = 0.5
"""How long :meth:`ClockClient.start` tries for a first estimate before going on without one."""


class ClockServer:
    """The coordinator's side: its clock becomes the reference and answers ``igbt/<rig>/clock``."""

    def __init__(self, session: zenoh.Session, rig_name: str, clock: RigClock = CLOCK, instance: int = 0) -> None:
        self.clock = clock
        clock.become_reference()
        self.instance = instance or wire.new_instance()
        self.counts: Counter = Counter()
        self._request = wire.WireDecoder(wire.ClockRequest, None, self.counts)
        self._seq = 0
        self._lock = threading.Lock()
        self._queryable = session.declare_queryable(wire.key(rig_name, "clock"), self._on_query)

    def _on_query(self, query: zenoh.Query) -> None:
        receive_ns = self.clock.now_ns()
        try:
            origin = 0
            if query.payload is not None:
                req = self._request.try_decode(query.payload.to_bytes())
                if req is None:
                    return  # counted; an unreadable query gets no answer
                origin = req.origin_ns
            with self._lock:
                self._seq += 1
                seq = self._seq
            transmit_ns = self.clock.now_ns()
            reply = wire.ClockReply(
                seq=seq,
                stamp_ns=transmit_ns,
                instance=self.instance,
                receive_ns=receive_ns,
                transmit_ns=transmit_ns,
                origin_ns=origin,
            )
            query.reply(query.key_expr, wire.encode(reply), express=True)  # (a reply has its query's priority)
        except Exception as exc:  # noqa: BLE001 - a query must never take the coordinator's callback down
            self.counts["ClockRequest.unusable"] += 1
            logger.debug("clock query not answered: %s: %s", type(exc).__name__, exc)

    def close(self) -> None:
        self._queryable.undeclare()


class ClockClient:
    """A background estimator of rig time for one process (agents, UI, recorder, emulators, replay).

    :meth:`start` runs the exchange every :data:`PERIOD_S` until :meth:`close`. ``clock`` (the
    process's :data:`agents.rig_clock.CLOCK` by default) takes each new estimate; a reference clock
    (the coordinator shares this process) is left alone.
    """

    def __init__(
        self, session: zenoh.Session, rig_name: str, clock: RigClock = CLOCK, period_s: float = PERIOD_S
    ) -> None:
        self.session = session
        self.key = wire.key(rig_name, "clock")
        self.clock = clock
        self.period_s = period_s
        self.estimator = ClockEstimator()
        self.counts: Counter = Counter()
        self._decoder = wire.WireDecoder(wire.ClockReply, None, self.counts)
        self._instance = 0
        self._t_answered_ns = 0
        self._seq = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.answered = 0
        """Exchanges that gave a sample."""
        self.unanswered = 0

    def start(self, first_s: float = FIRST_S) -> ClockClient:
        """Try for a first estimate for up to ``first_s`` (a coordinator that is up answers within
        milliseconds, and what this process stamps from then on is rig time), then go on in the
        background."""
        deadline = time.monotonic() + first_s
        while first_s > 0 and not self.clock.synced and time.monotonic() < deadline:
            if self.exchange(timeout_s=max(0.05, deadline - time.monotonic())) is None:
                self._stop.wait(0.05)
        self._thread = threading.Thread(target=self._loop, name="rig-clock", daemon=True)
        self._thread.start()
        return self

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.exchange()
            except Exception as exc:  # noqa: BLE001 - the estimator keeps the last estimate and tries again
                self.counts["ClockClient.error"] += 1
                logger.debug("clock exchange failed: %s: %s", type(exc).__name__, exc)

    def exchange(self, timeout_s: float = TIMEOUT_S) -> ClockSample | None:
        """One query and its reply: the sample taken (None: unanswered or refused)."""
        replies: list[tuple[bytes, int]] = []
        done = threading.Event()
        mono = self.clock.mono_ns

        def on_reply(reply: zenoh.Reply) -> None:
            t3 = mono()
            if reply.ok is not None:
                replies.append((reply.ok.payload.to_bytes(), t3))
                done.set()

        self._seq += 1
        t0 = mono()
        request = wire.ClockRequest(seq=self._seq, stamp_ns=self.clock.now_ns(), origin_ns=t0)
        self.session.get(
            self.key,
            zenoh.handlers.Callback(on_reply, done.set),
            payload=wire.encode(request),
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=timeout_s,
            priority=zenoh.Priority.REAL_TIME,
            express=True,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        if not done.wait(timeout_s + 0.5) or not replies:
            self.unanswered += 1
            return None
        taken = self._pick(list(replies), t0)
        if taken is None:
            return None
        msg, t3 = taken
        sample = ClockSample.of(t0, msg.receive_ns, msg.transmit_ns, t3)
        self.answered += 1
        self._t_answered_ns = t3
        first = not self.clock.synced
        if self.estimator.add(sample) and self.estimator.best is not None:
            self.clock.set_estimate(self.estimator.best)
            if first and not self.clock.reference:
                logger.info(
                    "rig clock from the coordinator: %+.3f ms from this machine's wall clock (round trip %.2f ms)",
                    self.clock.wall_offset_ns() / 1e6,
                    sample.rtt_ns / 1e6,
                )
        return sample

    def _pick(self, replies: list[tuple[bytes, int]], t0: int) -> tuple[wire.ClockReply, int] | None:
        """The reply of the current reference instance; another instance's only once the current one
        has been silent for :data:`agents.messages.SENDER_SILENCE_S` (a restarted coordinator, or
        ``igbt replay --drive`` standing in for none), which resets the estimator."""
        others = []
        for payload, t3 in replies:
            msg = self._decoder.try_decode(payload)
            if msg is None or msg.origin_ns != t0:
                continue
            if msg.instance == self._instance:
                return msg, t3
            others.append((msg, t3))
        if not others:
            return None
        silent_s = (others[0][1] - self._t_answered_ns) / 1e9
        if self._instance and silent_s < wire.SENDER_SILENCE_S:
            self.counts["ClockReply.foreign_instance"] += 1
            return None
        if self._instance:
            logger.info("a new rig clock reference (instance %d): estimating afresh", others[0][0].instance)
        self._instance = others[0][0].instance
        self.estimator.reset()
        return others[0]

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=TIMEOUT_S + 1.0)


def start_client(session: zenoh.Session, rig_name: str) -> ClockClient:
    """Estimate rig time for this process from now on (see :class:`ClockClient`)."""
    return ClockClient(session, rig_name).start()
