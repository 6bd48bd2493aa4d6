"""Keyboard control of a recording in a terminal (no X server needed).

Keys: → or ``n`` next (save the episode, go on), ← or ``r`` redo (drop it, record it again),
space start now, ``f`` mark the episode failed, ``s`` stop (save, stay idle), Esc or ``q``
quit (save and end). The terminal is put in cbreak mode (keys arrive without Enter, no
echo) only while the reader runs, and restored on close, also after an exception.
"""

from __future__ import annotations

import os
import select
import sys
import termios
import threading
import tty
from collections.abc import Callable
from typing import Any

KEYS = {
    "\x1b[C": "next",
    "n": "next",
    "\x1b[D": "discard",
    "r": "discard",
    " ": "record",
    "f": "mark_failed",
    "s": "stop",
    "\x1b": "quit",
    "q": "quit",
}
HELP = "keys: → next · ← redo · space start · f failed · s stop · esc quit"


def decode_keys(data: str) -> list[str]:
    """The actions in a chunk of terminal input (arrow keys are 3-byte escape sequences)."""
    out, i = [], 0
    while i < len(data):
        if data.startswith("\x1b[", i) and i + 2 < len(data):
            seq = data[i : i + 3]
            i += 3
        else:
            seq = data[i]
            i += 1
        action = KEYS.get(seq) or KEYS.get(seq.lower())
        if action:
            out.append(action)
    return out


class KeyReader:
    """Reads stdin on a thread while it is a terminal; calls ``on_action`` per key."""

    def __init__(self, on_action: Callable[[str], None], stream=None) -> None:
        self.on_action = on_action
        self.stream = stream if stream is not None else sys.stdin
        self._saved: list[Any] | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def active(self) -> bool:
        return self._thread is not None

    def start(self) -> KeyReader:
        try:
            fd = self.stream.fileno()
        except (AttributeError, ValueError, OSError):
            return self
        if not os.isatty(fd):
            return self
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        self._thread = threading.Thread(target=self._run, args=(fd,), name="recorder-keys", daemon=True)
        self._thread.start()
        return self

    def _run(self, fd: int) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            data = os.read(fd, 32).decode(errors="ignore")
            for action in decode_keys(data):
                self.on_action(action)

    def close(self) -> None:
        """Idempotent: stop reading and restore the terminal."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._saved is not None:
            termios.tcsetattr(self.stream.fileno(), termios.TCSADRAIN, self._saved)
            self._saved = None
