"""The rig's clock: one timebase for every stamp, whatever the machines' wall clocks say.

Every ``stamp_ns`` on the wire is *rig time*: the coordinator's clock. Each process keeps a
:class:`RigClock` that gives rig time from its own ``time.monotonic_ns()`` plus an offset:

- the coordinator's clock is the reference (:meth:`RigClock.become_reference`): its wall clock
  when it started, advanced by its monotonic clock. A later step of the coordinator's wall clock
  (chrony's ``makestep``, an operator's ``date -s``) therefore moves nothing: rig time does not
  jump, so neither the coordinator's own checks nor anyone else's misjudge a stamp, and there is
  nothing for the others to re-converge to. (Following the wall clock instead would make every
  stamp in flight look that much older or newer until all processes had re-estimated.) Only a
  new coordinator starts a new timebase, and the estimators reset on its new instance.
- every other process estimates the offset of rig time from its own monotonic clock with an
  NTP-style exchange (agents/clock_sync.py; :class:`ClockEstimator` below is the pure logic).
  A step of its own wall clock has no effect either: only the monotonic clock is used.
- until the first estimate (the coordinator is not up yet) rig time *is* the local wall clock,
  ``time.time_ns()``, so one host behaves exactly as before.

Monotonic clocks are slewed by NTP like the wall clock but never stepped; they stop during a
system suspend, which is what the estimator's step detection is for (a laptop agent resumed, a
coordinator's VM paused): samples that consistently disagree with the estimate replace it.

One clock per process, :data:`CLOCK`; :func:`now_ns` is rig time.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

logger = logging.getLogger(__name__)

WINDOW_S = 4.0
"""Samples older than this leave the estimator's window (a crystal's drift, up to ~100 ppm,
moves the offset by 0.4 ms over the window: within :data:`TOLERANCE_NS`)."""
WINDOW_SAMPLES = 64
TOLERANCE_NS = 1_000_000
"""Slack added to each sample's bounds before two of them are said to disagree (drift, rounding)."""
STEP_SAMPLES = 3
"""Consecutive samples that agree with each other but not with the estimate: the clock has
stepped, and they become the new window. At the client's 10 Hz that is about 0.3 s."""


@dataclass(frozen=True, slots=True)
class ClockSample:
    """One exchange: the reference's offset from the local monotonic clock, bounded by the round trip.

    With ``t0`` (request sent, local), ``t1`` (request received, reference), ``t2`` (reply sent,
    reference) and ``t3`` (reply received, local), causality alone bounds the true offset to
    ``[t2 - t3, t1 - t0]``, an interval of width ``rtt_ns``; ``offset_ns`` is its middle. However
    asymmetric the two directions' delays are, the error is at most ``rtt_ns / 2``.
    """

    offset_ns: int
    """Reference minus local monotonic clock."""
    rtt_ns: int
    """Round trip without the reference's own processing time."""
    at_ns: int
    """Local monotonic time of the reply (``t3``)."""

    @staticmethod
    def of(t0_ns: int, t1_ns: int, t2_ns: int, t3_ns: int) -> ClockSample:
        rtt = max(0, (t3_ns - t0_ns) - (t2_ns - t1_ns))
        return ClockSample(((t1_ns - t0_ns) + (t2_ns - t3_ns)) // 2, rtt, t3_ns)

    @property
    def low_ns(self) -> int:
        return self.offset_ns - self.rtt_ns // 2 - TOLERANCE_NS

    @property
    def high_ns(self) -> int:
        return self.offset_ns + (self.rtt_ns + 1) // 2 + TOLERANCE_NS

    def agrees(self, other: ClockSample) -> bool:
        """The two bounds overlap: both can be right about one offset."""
        return self.low_ns <= other.high_ns and other.low_ns <= self.high_ns


class ClockEstimator:
    """The offset of a reference clock from the local monotonic clock, from a stream of samples.

    The estimate is the sample with the smallest round trip among those of the last
    :data:`WINDOW_S` (NTP's clock filter: the shortest round trip has the least room for delay
    and asymmetry). A sample whose bounds do not overlap the estimate's is not taken into the
    window; :data:`STEP_SAMPLES` such samples in a row that agree with each other mean the
    reference (or the local monotonic clock) stepped, and they replace the window.
    """

    def __init__(self) -> None:
        self._window: deque[ClockSample] = deque(maxlen=WINDOW_SAMPLES)
        self._pending: deque[ClockSample] = deque(maxlen=STEP_SAMPLES)
        self.best: ClockSample | None = None
        self.steps = 0
        """Steps detected so far."""
        self.samples = 0
        self.last_rtt_ns = -1
        """Round trip of the newest sample (a link figure; the estimate uses the best one)."""

    def reset(self) -> None:
        """Forget everything (the reference changed: a new coordinator instance)."""
        self._window.clear()
        self._pending.clear()
        self.best = None

    def add(self, s: ClockSample) -> bool:
        """Take one sample; True when the estimate changed."""
        self.samples += 1
        self.last_rtt_ns = s.rtt_ns
        before = self.best
        if self.best is None or s.agrees(self.best):
            self._pending.clear()
            self._window.append(s)
        else:
            if self._pending and not all(s.agrees(p) for p in self._pending):
                self._pending.clear()
            self._pending.append(s)
            if len(self._pending) < STEP_SAMPLES:
                return False
            self.steps += 1
            moved = s.offset_ns - self.best.offset_ns
            logger.info("the rig clock stepped by %+.3f s; re-estimated from %d samples", moved / 1e9, STEP_SAMPLES)
            self._window.clear()
            self._window.extend(self._pending)
            self._pending.clear()
        while len(self._window) > 1 and s.at_ns - self._window[0].at_ns > WINDOW_S * 1e9:
            self._window.popleft()
        self.best = min(self._window, key=lambda x: (x.rtt_ns, -x.at_ns))
        return self.best is not before


class RigClock:
    """Rig time in one process: ``mono_ns() + offset``, or the wall clock until there is an offset.

    ``mono_ns`` and ``wall_ns`` are the local clocks (injectable for tests).
    """

    def __init__(
        self, mono_ns: Callable[[], int] = time.monotonic_ns, wall_ns: Callable[[], int] = time.time_ns
    ) -> None:
        self.mono_ns = mono_ns
        self.wall_ns = wall_ns
        self._offset_ns: int | None = None
        self.reference = False
        """True in the coordinator: this clock defines rig time; nobody estimates it."""
        self.rtt_ns = -1
        """Round trip of the exchange behind the estimate (-1: none yet; 0: the reference)."""
        self.error_ns = -1
        """Bound of the estimate's error (half that round trip; -1: none yet)."""
        self._lock = threading.Lock()

    def now_ns(self) -> int:
        """Rig time now."""
        offset = self._offset_ns
        return self.wall_ns() if offset is None else self.mono_ns() + offset

    @property
    def synced(self) -> bool:
        """True once rig time comes from the reference (an estimate, or this is the reference)."""
        return self._offset_ns is not None

    def become_reference(self) -> None:
        """This process's clock defines rig time from now on: its wall clock now, then its monotonic clock."""
        with self._lock:
            if not self.reference:
                self._offset_ns = self.wall_ns() - self.mono_ns()
                self.reference, self.rtt_ns, self.error_ns = True, 0, 0

    def set_estimate(self, sample: ClockSample) -> None:
        """Use the estimator's best sample (ignored by the reference)."""
        with self._lock:
            if self.reference:
                return
            self._offset_ns = sample.offset_ns
            self.rtt_ns = sample.rtt_ns
            self.error_ns = (sample.rtt_ns + 1) // 2

    def wall_offset_ns(self) -> int:
        """Rig time minus this machine's wall clock (0 until synced): what chrony would have to fix."""
        offset = self._offset_ns
        if offset is None:
            return 0
        return self.mono_ns() + offset - self.wall_ns()

    def forget(self) -> None:
        """Back to the local wall clock (tests; a process that leaves its rig)."""
        with self._lock:
            self._offset_ns, self.reference, self.rtt_ns, self.error_ns = None, False, -1, -1


CLOCK = RigClock()
"""This process's rig clock."""


def now_ns() -> int:
    """Rig time now (:data:`CLOCK`): the stamp of every message this process sends."""
    return CLOCK.now_ns()
