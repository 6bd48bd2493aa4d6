"""The latest-wins receiver of one arm's messages, shared by agents, coordinator and UI.

States and commands are latest-value samples (docs/protocol.md): a receiver keeps the
newest acceptable message per arm and when it arrived. :class:`LatestReceiver` does that
for one key in three steps, each of which rejects and counts (``counts["ArmState.stale"]``,
...):

1. :meth:`LatestReceiver.decode`: :class:`agents.messages.WireDecoder` (size, types, ranges,
   joint count, stamps);
2. the message must name the arm it arrived for (``<Type>.wrong_arm``);
3. :class:`agents.messages.SenderGuard` (one sender instance at a time, increasing ``seq``).

Decoding is split from :meth:`LatestReceiver.take` so a caller can decode outside its own
lock and take (steps 2-3 and the store) inside it; :meth:`LatestReceiver.offer` does both.
Freshness (deadman, ``stale_ms``) stays with the caller, which knows its limits.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Generic, TypeVar

from agents import messages as wire

M = TypeVar("M", wire.ArmState, wire.ArmCommand)


class LatestReceiver(Generic[M]):
    """The newest acceptable ``cls`` message for ``arm``: ``msg`` (None until one is taken) and
    ``t_rx`` (its arrival, ``time.monotonic()``)."""

    __slots__ = ("arm", "counts", "decoder", "guard", "msg", "name", "t_rx")

    def __init__(self, cls: type[M], arm: str, n_joints: int | None, counts: Counter) -> None:
        self.arm = arm
        self.name = cls.__name__
        self.counts = counts
        self.decoder: wire.WireDecoder[M] = wire.WireDecoder(cls, n_joints, counts)
        self.guard = wire.SenderGuard()
        self.msg: M | None = None
        self.t_rx = 0.0

    def decode(self, payload: bytes) -> M | None:
        """Step 1: the decoded message, or None (rejected and counted)."""
        return self.decoder.try_decode(payload)

    def take(self, msg: M | None, now: float | None = None) -> M | None:
        """Steps 2-3 for a decoded message: keep and return it, or None (rejected and counted)."""
        if msg is None:
            return None
        if msg.arm != self.arm:
            self.counts[f"{self.name}.wrong_arm"] += 1
            return None
        now = time.monotonic() if now is None else now
        refused = self.guard.check(msg, now)
        if refused:
            self.counts[f"{self.name}.{refused}"] += 1
            return None
        self.msg, self.t_rx = msg, now
        return msg

    def offer(self, payload: bytes, now: float | None = None) -> M | None:
        """Decode and take."""
        return self.take(self.decode(payload), now)

    def release(self) -> None:
        """The sender is gone (its liveliness token): the next instance is taken at once."""
        self.guard.release()

    def conflict(self, now: float) -> str:
        """Why nothing from this key may be acted on now (two senders behind one instance), or ""."""
        return self.guard.conflict(now)
