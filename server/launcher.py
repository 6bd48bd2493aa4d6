"""Start, watch and stop the processes of a rig on this machine (used by ``igbt demo``).

Each process is the real command (``igbt emulate``, ``igbt agent``, ``igbt
coordinator``, ``igbt ui``) in a child process with its output prefixed and
forwarded. Start-up waits for each process's ready line; shutdown goes in the
safe order: agents first (they leave the arms safe), then the coordinator and
the UI, then the emulated buses, then the Zenoh router, each with SIGINT, then SIGTERM, then SIGKILL.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence

from agents.errors import IgbtError


class Child:
    """One child process with line-prefixed output and a wait for a ready line."""

    def __init__(self, name: str, argv: Sequence[str], ready: Callable[[str], bool], *,
                 echo: bool = True, env: dict | None = None) -> None:
        self.name = name
        self.argv = list(argv)
        self.lines: list[str] = []
        self._ready = threading.Event()
        self._is_ready = ready
        self._echo = echo
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     env=full_env, start_new_session=True)
        self._reader = threading.Thread(target=self._read, name=f"out-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            if len(self.lines) > 2000:
                del self.lines[:1000]
            if self._echo:
                print(f"{self.name:>12} | {line}", flush=True)
            if not self._ready.is_set() and self._is_ready(line):
                self._ready.set()
        self._ready.set()

    def wait_ready(self, timeout_s: float) -> None:
        if not self._ready.wait(timeout_s) or self.proc.poll() is not None:
            tail = "\n".join(self.lines[-15:])
            raise IgbtError(f"{self.name} did not start ({' '.join(self.argv)}); its last output:\n{tail}")

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(sig)
            except ProcessLookupError:
                pass

    def stop(self, timeout_s: float = 8.0, *, interrupted: bool = False) -> int | None:
        """SIGINT (unless ``interrupted``: already sent), then SIGTERM, then SIGKILL; the exit code.

        A process gets each signal once: a second SIGINT would interrupt its own safe teardown.
        """
        steps = ((None if interrupted else signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0))
        for sig, wait in steps:
            if self.proc.poll() is not None:
                break
            if sig is not None:
                self.signal(sig)
            try:
                self.proc.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        self._reader.join(timeout=2.0)
        return self.proc.poll()


def igbt_argv(*args: str) -> list[str]:
    """The command line of an ``igbt`` subcommand with this interpreter."""
    return [sys.executable, "-m", "server.cli", *args]


class Launcher:
    """A group of children stopped in reverse start order within groups (see module docstring)."""

    STOP_ORDER = ("record", "agent", "coordinator", "ui", "emulate", "router")
    """The recorder first (it saves the episode in progress while states still flow), then the
    agents (they leave the arms safe), ...; kinds not listed stop last, before nothing."""

    def __init__(self, echo: bool = True) -> None:
        self.children: list[tuple[str, Child]] = []
        self.echo = echo
        self._stopped = False

    def start(self, kind: str, name: str, args: Sequence[str], ready: Callable[[str], bool],
              timeout_s: float = 30.0) -> Child:
        child = Child(name, igbt_argv(*args), ready, echo=self.echo)
        self.children.append((kind, child))
        child.wait_ready(timeout_s)
        return child

    def dead(self) -> list[Child]:
        return [c for _, c in self.children if c.proc.poll() is not None]

    def stop(self) -> dict[str, int | None]:
        """Stop everything in the safe order; idempotent. Returns exit codes by name."""
        codes: dict[str, int | None] = {}
        if self._stopped:
            return codes
        self._stopped = True
        others = tuple(dict.fromkeys(k for k, _ in self.children if k not in self.STOP_ORDER))
        for kind in (*self.STOP_ORDER[:-1], *others, self.STOP_ORDER[-1]):
            group = [c for k, c in self.children if k == kind]
            for c in group:  # signal the whole group first, then wait: faster and still ordered
                c.signal(signal.SIGINT)
            for c in group:
                codes[c.name] = c.stop(interrupted=True)
        return codes

    def wait(self, stop: threading.Event, poll_s: float = 0.2) -> Child | None:
        """Block until ``stop`` is set or a child dies; the dead child, if any."""
        while not stop.wait(poll_s):
            dead = self.dead()
            if dead:
                return dead[0]
        return None


def wait_for(predicate: Callable[[], bool], timeout_s: float, poll_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


def set_priority(pid: int, nice: int) -> bool:
    """Give a process (and its scheduler autogroup) the niceness ``nice``; False if refused.

    With ``kernel.sched_autogroup_enabled`` every session is one scheduling group competing at
    the group's niceness, so the nice value of a child started in its own session counts for
    nothing against other sessions' work unless the group gets it too (/proc/PID/autogroup).
    Negative values need root (or CAP_SYS_NICE).
    """
    ok = True
    try:
        os.setpriority(os.PRIO_PROCESS, pid, nice)
    except OSError:
        ok = False
    try:
        with open(f"/proc/{pid}/autogroup", "w") as f:
            f.write(str(nice))
    except OSError:
        pass
    return ok
