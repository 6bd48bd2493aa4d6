"""What an impaired network does to each packet, one direction at a time (pure logic, no I/O).

:class:`Impairment` says what a direction of a link does; :class:`Direction` applies it to packets
as they arrive and says when each leaves (never, once, or twice). server/netbench/tun_link.py runs
two of them between a pair of TUN devices, so every protocol (TCP, UDP, Zenoh's handshakes)
meets the same real network effects: TCP sees real losses and retransmits, UDP loses datagrams.

Semantics (close to Linux netem's, which this kernel lacks):

- ``cut``: every packet is dropped (a pulled cable that the hosts do not notice).
- ``loss``: each packet is dropped with this probability, independently.
- ``delay_ms`` and ``jitter_ms``: each packet is held ``delay_ms`` plus a uniform draw in
  ``[-jitter_ms, +jitter_ms]`` (never less than zero). Packets keep their order: one whose draw
  would overtake an earlier one leaves right after it (a real path reorders rarely).
- ``reorder``: with this probability a packet skips the delay line and leaves at once (netem's
  reorder), overtaking the packets held before it.
- ``duplicate``: with this probability a packet leaves twice.
- ``rate_kbit_s``: a bandwidth cap (0: none). Each packet occupies the link for its size at this
  rate; at most ``queue_packets`` wait for it, and one arriving at a full queue is dropped (a tail
  drop, as a router's buffer does).
"""

from __future__ import annotations

import math
import random
from collections import deque

import msgspec

MAX_DELAY_MS = 10_000.0
"""Longest delay or jitter one direction accepts (a satellite hop is ~600 ms)."""


class Impairment(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What one direction of a link does to its packets (all zero: a clean link)."""

    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    rate_kbit_s: float = 0.0
    queue_packets: int = 1000
    cut: bool = False

    def __post_init__(self) -> None:
        for name in ("delay_ms", "jitter_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= MAX_DELAY_MS):
                raise ValueError(f"{name} = {value!r}: give 0 to {MAX_DELAY_MS:g} ms")
        for name in ("loss", "duplicate", "reorder"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name} = {value!r}: give a probability from 0 to 1 (0.05 is 5 %)")
        if not (math.isfinite(self.rate_kbit_s) and self.rate_kbit_s >= 0.0):
            raise ValueError(f"rate_kbit_s = {self.rate_kbit_s!r}: give kbit/s, or 0 for no cap")
        if not 1 <= self.queue_packets <= 1_000_000:
            raise ValueError(f"queue_packets = {self.queue_packets!r}: give 1 to 1000000")

    def describe(self) -> str:
        """A short human form, e.g. ``10 ms +-5 ms, 5 % loss``."""
        if self.cut:
            return "cut"
        parts = [f"{self.delay_ms:g} ms" + (f" +-{self.jitter_ms:g} ms" if self.jitter_ms else "")]
        for name, value in (("loss", self.loss), ("duplicated", self.duplicate), ("reordered", self.reorder)):
            if value:
                parts.append(f"{value * 100:g} % {name}")
        if self.rate_kbit_s:
            parts.append(f"{self.rate_kbit_s:g} kbit/s")
        return ", ".join(parts)


CLEAN = Impairment()


class DirectionStats(msgspec.Struct, kw_only=True):
    """Packets one direction saw, by fate."""

    arrived: int = 0
    sent: int = 0
    lost: int = 0
    cut: int = 0
    queue_full: int = 0
    duplicated: int = 0
    reordered: int = 0


class Direction:
    """Applies one :class:`Impairment` to the packets of one direction, as they arrive."""

    def __init__(self, impairment: Impairment = CLEAN, rng: random.Random | None = None) -> None:
        self.impairment = impairment
        self.rng = rng or random.Random()
        self.stats = DirectionStats()
        self._last_release_s = -math.inf
        self._link_free_s = -math.inf
        self._in_queue: deque[float] = deque()
        """Release times of the packets waiting for the rate-capped link (oldest first)."""

    def set(self, impairment: Impairment) -> None:
        """Change what the direction does; packets already held keep their release times."""
        self.impairment = impairment

    def admit(self, now_s: float, size_bytes: int) -> list[float]:
        """When the packet that arrived at ``now_s`` leaves: ``[]`` (dropped), one time, or two."""
        imp, rng, st = self.impairment, self.rng, self.stats
        st.arrived += 1
        if imp.cut:
            st.cut += 1
            return []
        if imp.loss and rng.random() < imp.loss:
            st.lost += 1
            return []
        if imp.rate_kbit_s:
            while self._in_queue and self._in_queue[0] <= now_s:
                self._in_queue.popleft()
            if len(self._in_queue) >= imp.queue_packets:
                st.queue_full += 1
                return []
            self._link_free_s = max(self._link_free_s, now_s) + size_bytes * 8 / (imp.rate_kbit_s * 1e3)
            on_wire_s = self._link_free_s
            self._in_queue.append(on_wire_s)
        else:
            on_wire_s = now_s
        if imp.reorder and rng.random() < imp.reorder:
            st.reordered += 1
            release = on_wire_s
        else:
            jitter_s = rng.uniform(-imp.jitter_ms, imp.jitter_ms) / 1e3 if imp.jitter_ms else 0.0
            release = max(on_wire_s + max(imp.delay_ms / 1e3 + jitter_s, 0.0), self._last_release_s)
            self._last_release_s = release
        times = [release]
        if imp.duplicate and rng.random() < imp.duplicate:
            st.duplicated += 1
            times.append(release)
        st.sent += len(times)
        return times
