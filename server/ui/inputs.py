"""What the page sends is input from outside: a bad message is refused with one log line and counted.

A message from the page can be bad in three places, and each gets the same treatment
(one line ``[ui] refused a page message: ...``, counted in :attr:`PageInputs.refused` per
kind, never a traceback):

- our widget callbacks (server/ui/controls.py, operator.py, recording.py): each is wrapped
  by :meth:`PageInputs.callback`, which runs the widget's check first (a dropdown value among
  its options, a slider value finite and within its range, a position finite and near the rig,
  a text not too long) and catches whatever the callback raises;
- viser's own handling of a message on its event loop (a property the widget does not have,
  a value that does not cast): the loop's exception handler (:meth:`PageInputs.install`);
- a frame that does not decode (the connection is dropped by viser): the ``websockets.server``
  logger, whose "connection handler failed" records carry a traceback, gets a filter.

Logging: the first LOG_FIRST refusals of each kind get a line, then one line every LOG_EVERY
(with the count), so a page that floods cannot flood the log.
"""

from __future__ import annotations

import logging
import math
import threading
from collections import Counter
from collections.abc import Callable
from typing import Any

import viser

logger = logging.getLogger(__name__)
LOG_FIRST = 10
LOG_EVERY = 1000
MAX_TEXT_CHARS = 2000
"""Longest text a page may put in a text field (operator notes)."""
MAX_POSITION_M = 5.0
"""A dragged handle farther than this from the world origin is refused (the rigs are ~1 m)."""


def position_problem(position, max_m: float = MAX_POSITION_M) -> str | None:
    try:
        p = [float(x) for x in position]
    except (TypeError, ValueError):
        return f"position {position!r} is not three numbers"
    if len(p) != 3 or not all(math.isfinite(x) for x in p):
        return f"position {position!r} is not three finite numbers"
    if math.sqrt(sum(x * x for x in p)) > max_m:
        return f"position {tuple(round(x, 2) for x in p)} is more than {max_m:g} m from the rig"
    return None


def _finite(v) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


class PageInputs:
    """Counts and logs the page's refused messages (one per UI)."""

    def __init__(self) -> None:
        self.refused: Counter[str] = Counter()
        """Refused page messages per kind (the widget, or ``viser`` / ``websocket``)."""
        self._lock = threading.Lock()

    def refuse(self, kind: str, reason: str) -> None:
        with self._lock:
            self.refused[kind] += 1
            n = self.refused[kind]
        if n <= LOG_FIRST or n % LOG_EVERY == 0:
            more = (
                f" ({n} from {kind} so far; only every {LOG_EVERY}th is logged)"
                if n == LOG_FIRST
                else (f" ({n} from {kind} so far)" if n > LOG_FIRST else "")
            )
            logger.warning("refused a page message (%s): %s%s", kind, reason, more)

    def callback(self, kind: str, fn: Callable, check: Callable[[], str | None] | None = None) -> Callable:
        """``fn`` as a viser callback: ``check()`` first (a reason refuses the message), and no exception escapes."""

        def run(event) -> None:
            try:
                reason = check() if check is not None else None
                if reason is not None:
                    self.refuse(kind, reason)
                    return
                fn(event)
            except Exception as exc:  # noqa: BLE001 - a message from the page must never end in a traceback
                self.refuse(kind, f"{type(exc).__name__}: {str(exc)[:200]}")

        return run

    # -- widgets: the check, and the last good value put back when a message is refused ----------
    def _guarded_value(self, handle, fn: Callable, ok: Callable[[Any], bool], why: Callable[[Any], str]):
        good = [handle.value]

        def check() -> str | None:
            value = handle.value
            if ok(value):
                good[0] = value
                return None
            handle.value = good[0]  # what the page shows goes back to what is in force
            return why(value)

        return self.callback(handle.label, fn, check)

    def slider(self, handle, fn: Callable) -> Callable:
        """Callback of a slider: a value not finite or outside min..max is refused."""
        return self._guarded_value(
            handle,
            fn,
            lambda v: _finite(v) and handle.min <= float(v) <= handle.max,
            lambda v: f"{handle.label!r} = {v!r} is outside {handle.min:g}..{handle.max:g}",
        )

    def dropdown(self, handle, fn: Callable) -> Callable:
        """Callback of a dropdown: a value not among its options is refused."""
        return self._guarded_value(
            handle,
            fn,
            lambda v: v in handle.options,
            lambda v: f"{handle.label!r} = {str(v)[:80]!r} is not one of {', '.join(handle.options)}",
        )

    def text(self, handle, fn: Callable, max_chars: int = MAX_TEXT_CHARS) -> Callable:
        """Callback of a text field: more than ``max_chars`` characters is refused."""
        return self._guarded_value(
            handle,
            fn,
            lambda v: isinstance(v, str) and len(v) <= max_chars,
            lambda v: f"{handle.label!r}: {len(str(v))} characters (at most {max_chars})",
        )

    def checkbox(self, handle, fn: Callable) -> Callable:
        return self.callback(handle.label, fn)

    def button(self, handle, fn: Callable) -> Callable:
        return self.callback(handle.label, fn)

    # -- viser's own message handling --------------------------------------------------------
    def install(self, server: viser.ViserServer) -> None:
        """One line instead of a traceback for what fails inside viser while it handles a page message."""
        loop = server.get_event_loop()
        loop.call_soon_threadsafe(loop.set_exception_handler, self._loop_exception)
        logging.getLogger("websockets.server").addFilter(self._websocket_record)

    def uninstall(self) -> None:
        logging.getLogger("websockets.server").removeFilter(self._websocket_record)

    def _loop_exception(self, _loop, context: dict) -> None:
        exc = context.get("exception")
        if exc is None:
            what = str(context.get("message"))
        else:
            what = f"viser could not apply it ({type(exc).__name__}{': ' + str(exc)[:200] if str(exc) else ''})"
        self.refuse("viser", what)

    def _websocket_record(self, record: logging.LogRecord) -> bool:
        if not record.exc_info:
            return True
        exc = record.exc_info[1]
        self.refuse("websocket", f"{record.getMessage()}: {type(exc).__name__}: {str(exc)[:200]}; connection dropped")
        return False
