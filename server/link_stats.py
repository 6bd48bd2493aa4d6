"""Per arm, what its link does to its states: the share lost on the way, and holds per minute.

The coordinator feeds every state it takes (:meth:`LinkStats.on_state`) and reports the figures
in ``CoordinatorStatus.links`` (agents/messages.py's :class:`~agents.messages.LinkStatus`), which
the UI's link panel shows. An agent numbers its states ``seq`` 0, 1, 2, ... per instance, so
a gap in the numbers the coordinator took is a state that did not arrive (lost on a best-effort
link, or late and refused as out of order). Holds count each time the arm's own state goes from
not holding to holding.
"""

from __future__ import annotations

from collections import deque


class _ArmLink:
    def __init__(self) -> None:
        self.instance = -1
        self.taken: deque[tuple[float, int]] = deque()
        """(time, seq) of the states taken in the loss window, of the current instance."""
        self.holding = False
        self.hold_starts: deque[float] = deque()
        self.first_s: float | None = None


class LinkStats:
    """Loss over the last ``loss_window_s`` and holds over the last ``holds_window_s``, per arm."""

    def __init__(self, loss_window_s: float = 2.0, holds_window_s: float = 60.0) -> None:
        self.loss_window_s, self.holds_window_s = loss_window_s, holds_window_s
        self._arms: dict[str, _ArmLink] = {}

    def on_state(self, arm: str, instance: int, seq: int, holding: bool, now_s: float) -> None:
        """A state the coordinator took (decoded, in order)."""
        a = self._arms.setdefault(arm, _ArmLink())
        if a.first_s is None:
            a.first_s = now_s
        if instance != a.instance:  # a restarted agent numbers from 0 again
            a.instance = instance
            a.taken.clear()
        a.taken.append((now_s, seq))
        while a.taken and a.taken[0][0] < now_s - self.loss_window_s:
            a.taken.popleft()
        if holding and not a.holding:
            a.hold_starts.append(now_s)
        a.holding = holding
        while a.hold_starts and a.hold_starts[0] < now_s - self.holds_window_s:
            a.hold_starts.popleft()

    def loss(self, arm: str) -> float:
        """The share of ``arm``'s states missing from the loss window (0 with fewer than two)."""
        a = self._arms.get(arm)
        if a is None or len(a.taken) < 2:
            return 0.0
        sent = a.taken[-1][1] - a.taken[0][1] + 1
        return max(0.0, 1.0 - len(a.taken) / sent)

    def holds_per_min(self, arm: str, now_s: float) -> float:
        """Hold episodes that began in the holds window, per minute of the time seen (at most the window)."""
        a = self._arms.get(arm)
        if a is None or a.first_s is None:
            return 0.0
        seen_s = min(self.holds_window_s, max(now_s - a.first_s, 1.0))
        return len(a.hold_starts) * 60.0 / seen_s
