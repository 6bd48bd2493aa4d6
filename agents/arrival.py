"""Wake a loop when a sample arrives on a ring-channel subscriber, without a callback per sample.

The agent drains its command subscriber once a tick (a flood is dropped by Zenoh, never decoded
one by one). A leader that ticks on its commands (``arms.<arm>.tick``, agents/agent.py) also needs
to know when the next one is there. :class:`ArrivalSignal` runs one thread that blocks in the
channel's ``recv()`` (in Zenoh, without the GIL) for the *first* sample after each drain, keeps it
and sets :attr:`event`; it then waits until the loop has taken it. So it wakes the loop at most once
a tick, however many samples come, and the samples are handed over in the order they arrived: the
kept one (it came after the previous drain) before those still in the ring.

Use: ``first = signal.kept()``, then drain the ring, then ``signal.rearm()``.
"""

from __future__ import annotations

import logging
import threading

logger = logging.getLogger(__name__)


class ArrivalSignal:
    def __init__(self, subscriber, name: str) -> None:
        self._handler = subscriber.handler  # recv() on the handler: undeclaring the subscriber ends it
        self.event = threading.Event()
        """Set when a sample is kept; cleared by :meth:`kept`."""
        self._armed = threading.Event()
        self._armed.set()
        self._kept = None
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=f"arrival-{name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            self._armed.wait()
            if self._closed:
                return
            try:
                sample = self._handler.recv()
            except Exception as exc:  # noqa: BLE001 - the subscriber was undeclared: the channel is closed
                logger.debug("arrival signal ends: %s", exc)
                return
            self._armed.clear()
            self._kept = sample
            self.event.set()

    def kept(self):
        """The sample that arrived first since the last :meth:`rearm` (None if none yet)."""
        sample, self._kept = self._kept, None
        self.event.clear()
        return sample

    def rearm(self) -> None:
        """Wait for the next sample (call after draining the ring)."""
        if self._kept is None:
            self._armed.set()

    def close(self) -> None:
        """Let the thread end (it does once the subscriber is undeclared)."""
        self._closed = True
        self._armed.set()
