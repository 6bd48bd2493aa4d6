"""A loop-rate limiter that exposes its slack and never bursts to catch up.

``sleep()`` waits for the next tick on a fixed grid. When a tick is late the
grid moves forward (the missed ticks are dropped, not run back-to-back), the
overrun is counted and the slack of the last tick stays readable. The achieved
rate is measured over a sliding window of about a second.
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable

EARLIEST_FRACTION = 0.5
"""A loop woken early (:meth:`RateLimiter.sleep` with ``wake``) ticks no sooner than this share of a
period after its last tick: a stream of wake-ups, a flood of commands included, runs it at most
twice its rate."""
FALLBACK_PERIODS = 1.5
"""After a tick woken early, the grid's next deadline is this many periods away: a wake-up a little
late (the sender's jitter) still comes before the fallback tick, which is for when none comes."""


class RateLimiter:
    def __init__(
        self, rate_hz: float, *, warn: Callable[[str], object] | None = None, warn_every_s: float = 5.0
    ) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self._next = time.perf_counter() + self.period_s
        self.slack_s = 0.0
        """Time left before the deadline at the last sleep (negative: late)."""
        self.overruns = 0
        """Ticks that ended after their deadline."""
        self.dropped_ticks = 0
        """Grid ticks skipped because the loop was late by more than one period."""
        self._stamps: collections.deque[float] = collections.deque(maxlen=max(2, int(rate_hz) + 1))
        self._warn = warn
        self._warn_every_s = warn_every_s
        self._last_warn = 0.0

    def sleep(self, wake: threading.Event | None = None) -> bool:
        """Wait for the next tick of the grid. With ``wake``: or until it is set, but not sooner than
        :data:`EARLIEST_FRACTION` of a period after the last tick; a tick so woken restarts the grid
        from now (the next deadline :data:`FALLBACK_PERIODS` away). True when woken."""
        if wake is not None and self._woken(wake):
            return True
        now = time.perf_counter()
        self.slack_s = self._next - now
        if self.slack_s > 0:
            _precise_sleep(self._next)
            self._next += self.period_s
        else:
            self.overruns += 1
            late_ticks = int(-self.slack_s // self.period_s)
            self.dropped_ticks += late_ticks
            self._next += (late_ticks + 1) * self.period_s
            if self._warn is not None and now - self._last_warn > self._warn_every_s:
                self._last_warn = now
                self._warn(
                    f"loop late by {-self.slack_s * 1e3:.2f} ms at {self.rate_hz:g} Hz "
                    f"({self.overruns} overruns, {self.dropped_ticks} ticks dropped so far)"
                )
        self._stamps.append(time.perf_counter())
        return False

    def _woken(self, wake: threading.Event) -> bool:
        if self._stamps:
            _precise_sleep(self._stamps[-1] + EARLIEST_FRACTION * self.period_s)
        remaining = self._next - time.perf_counter()
        if remaining <= 0 or not wake.wait(remaining):
            return False
        now = time.perf_counter()
        self.slack_s = self._next - now
        self._next = now + FALLBACK_PERIODS * self.period_s
        self._stamps.append(now)
        return True

    @property
    def achieved_hz(self) -> float:
        """Ticks per second over the last window (0 until two ticks)."""
        if len(self._stamps) < 2:
            return 0.0
        span = self._stamps[-1] - self._stamps[0]
        return (len(self._stamps) - 1) / span if span > 0 else 0.0


def _precise_sleep(deadline: float) -> None:
    """Sleep until ``deadline`` (perf_counter). No spinning: on a 2-core machine running both
    agents, the coordinator and two emulators, a spin costs more than the ~60 us of OS
    wake-up jitter it would save (see docs/performance.md)."""
    remaining = deadline - time.perf_counter()
    if remaining > 0:
        time.sleep(remaining)
