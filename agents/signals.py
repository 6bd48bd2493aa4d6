"""SIGINT/SIGTERM as a stop request, the same way in every long-running command."""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_SIGNALLED = "_signalled"


def install_stop_handlers(stop: threading.Event, on_repeat: Callable[[], None] | None = None) -> dict:
    """Make SIGINT and SIGTERM set ``stop`` (a repeat calls ``on_repeat`` instead of killing).

    Only the main thread can install handlers; elsewhere (tests calling ``main``) this
    does nothing. Returns what :func:`restore_handlers` needs.
    """
    if threading.current_thread() is not threading.main_thread():
        return {}
    signalled = threading.Event()

    def handler(_signum, _frame) -> None:
        if stop.is_set() and on_repeat is not None:
            on_repeat()
        signalled.set()
        stop.set()

    previous: dict = {sig: signal.signal(sig, handler) for sig in _STOP_SIGNALS}
    previous[_SIGNALLED] = signalled
    return previous


def restore_handlers(previous: dict) -> None:
    """Put the previous handlers back, except after a stop signal: the process is on its way
    out, and a repeated Ctrl+C in its last steps (closing Zenoh) must not kill it with a
    traceback or a signal exit code, so further stop signals are then ignored."""
    signalled = previous.get(_SIGNALLED)
    for sig, handler in previous.items():
        if sig == _SIGNALLED:
            continue
        signal.signal(sig, signal.SIG_IGN if signalled is not None and signalled.is_set() else handler)
