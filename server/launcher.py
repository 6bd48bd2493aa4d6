"""Start, watch and stop the processes of a rig on this machine (used by ``igbt demo``).

Each process is the real command (``igbt emulate``, ``igbt agent``, ``igbt
coordinator``, ``igbt ui``) in a child process with its output prefixed and
forwarded. Start-up waits for each process's ready line; shutdown goes in the
safe order: agents first (they leave the arms safe), then the coordinator and
the UI, then the emulated buses, then the Zenoh router, each with SIGINT, then SIGTERM, then SIGKILL.

No child outlives the launcher, however it dies (even SIGKILL): each child started from the main
thread gets SIGTERM from the kernel when its parent dies (``PR_SET_PDEATHSIG``), and a watchdog
process holding the read end of a pipe from the launcher sees the pipe close, then sends SIGTERM to
every child it was told about and to their descendants, and SIGKILL after a grace period to what is
left. A child that closes its output before its ready line failed to start.

:func:`port_holder` names the process that listens on a TCP port (``igbt demo`` checks its ports
before it starts anything).
"""

from __future__ import annotations

import ctypes
import errno
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence

from agents import logs
from agents.errors import IgbtError


class Child:
    """One child process with line-prefixed output and a wait for a ready line."""

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        ready: Callable[[str], bool],
        *,
        echo: bool = True,
        env: dict | None = None,
    ) -> None:
        self.name = name
        self.argv = list(argv)
        self.lines: list[str] = []
        self._ready = threading.Event()
        self._is_ready = ready
        self._echo = echo
        self.ready_seen = False
        """The ready line was seen (an end of output before it means the child failed to start)."""
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.proc = subprocess.Popen(
            self.argv,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=full_env,
            start_new_session=True,
            preexec_fn=_death_signal_preexec(),
        )
        _WATCHDOG.watch(self.proc.pid)
        self._reader = threading.Thread(target=self._read, name=f"out-{name}", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None  # Popen(stdout=PIPE) above
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            if len(self.lines) > 2000:
                del self.lines[:1000]
            if self._echo:
                print(f"{self.name:>12} | {line}", flush=True)
            if not self._ready.is_set() and self._is_ready(line):
                self.ready_seen = True
                self._ready.set()
        self._ready.set()  # end of output: wait_ready() tells it apart from the ready line

    def wait_ready(self, timeout_s: float) -> None:
        """Return once the ready line was printed and the child still runs; IgbtError otherwise.

        A child that ends its output (exits, or closes its stdout) before its ready line failed to
        start: the error gives its exit code and its last output lines."""
        if not self._ready.wait(timeout_s):
            why = f"printed no ready line within {timeout_s:g} s"
        elif not self.ready_seen:
            try:
                code = self.proc.wait(2.0)
                why = f"ended its output before its ready line (exit code {code})"
            except subprocess.TimeoutExpired:
                why = "closed its output before its ready line and still runs (stopped now)"
                self.stop(timeout_s=2.0)
        elif self.proc.poll() is not None:
            why = f"exited right after its ready line (exit code {self.proc.returncode})"
        else:
            return
        tail = "".join(f"\n  {self.name} | {line}" for line in self.lines[-15:]) or " (no output)"
        raise IgbtError(
            f"{self.name} failed to start: it {why}; run `{' '.join(self.argv)}` by hand to "
            f"see why. Its last output:{tail}"
        )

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
    """The command line of an ``igbt`` subcommand with this interpreter; a long-running one gets this
    process's --log-level and --log-json (agents/logs.py) at the end."""
    from server.cli import LOGGED_COMMANDS

    passed = logs.child_args() if args and args[0] in LOGGED_COMMANDS else []
    return [sys.executable, "-m", "server.cli", *args, *passed]


class Launcher:
    """A group of children stopped in reverse start order within groups (see module docstring)."""

    STOP_ORDER = ("record", "agent", "coordinator", "ui", "emulate", "router")
    """The recorder first (it saves the episode in progress while states still flow), then the
    agents (they leave the arms safe), ...; kinds not listed stop last, before nothing."""

    def __init__(self, echo: bool = True) -> None:
        self.children: list[tuple[str, Child]] = []
        self.echo = echo
        self._stopped = False

    def start(
        self, kind: str, name: str, args: Sequence[str], ready: Callable[[str], bool], timeout_s: float = 60.0
    ) -> Child:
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


def line_is(text: str) -> Callable[[str], bool]:
    """A ready test for :meth:`Launcher.start`: the line is ``text`` (surrounding blanks aside)."""
    return lambda line: line.strip() == text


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


# -- children die with the launcher ------------------------------------------------------------
_PR_SET_PDEATHSIG = 1
_prctl: Callable[..., int] | None
try:
    _prctl = ctypes.CDLL(None, use_errno=True).prctl  # resolved here, not in the forked child
except (OSError, AttributeError):  # pragma: no cover - not Linux
    _prctl = None


def _death_signal_preexec() -> Callable[[], None] | None:
    """A ``preexec_fn`` that asks the kernel for SIGTERM when the parent dies, or None.

    The kernel sends it when the *thread* that forked exits, so only children forked from the main
    thread (which lives as long as the process) get it; the others rely on the watchdog alone.
    """
    if _prctl is None or threading.current_thread() is not threading.main_thread():
        return None
    parent = os.getpid()
    prctl = _prctl

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the request took effect
            os.kill(os.getpid(), signal.SIGKILL)

    return preexec


def _start_time(pid: int) -> str | None:
    """The process's start time in clock ticks (/proc/PID/stat field 22): a pid plus this names one
    process even after the pid is reused; None when there is no such process (or a zombie)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return None if fields[0] == b"Z" else fields[19].decode()


def _children_by_parent() -> dict[int, list[int]]:
    tree: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as f:
                ppid = int(f.read().rsplit(b")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        tree.setdefault(ppid, []).append(int(entry))
    return tree


def _watchdog_main(grace_s: float = 5.0) -> int:
    """The watchdog process: read ``PID START`` lines from stdin until it closes (the launcher
    died or exited), then SIGTERM every listed process still alive and its descendants, and
    SIGKILL after ``grace_s`` what is left."""
    for sig in (signal.SIGINT, signal.SIGHUP):  # a Ctrl+C is the launcher's to handle
        signal.signal(sig, signal.SIG_IGN)
    watched: dict[int, str] = {}
    for line in sys.stdin:
        pid, _, start = line.strip().partition(" ")
        if pid.isdigit():
            watched[int(pid)] = start
    targets = {pid: start for pid, start in watched.items() if _start_time(pid) == start}
    tree = _children_by_parent()
    todo = list(targets)
    while todo:  # descendants (a child's own children are still its children: it is alive)
        for kid in tree.get(todo.pop(), ()):
            start = _start_time(kid)
            if kid not in targets and start is not None:
                targets[kid] = start
                todo.append(kid)
    alive = lambda: [p for p, s in targets.items() if _start_time(p) == s]  # noqa: E731
    for pid in alive():
        try:
            os.kill(pid, signal.SIGTERM)
        except OSError:
            pass
    deadline = time.monotonic() + grace_s
    while alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    for pid in alive():
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
    return 0


class _Watchdog:
    """This process's watchdog (one, started with the first child); see :func:`_watchdog_main`."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pipe: int | None = None
        self.proc: subprocess.Popen | None = None

    def watch(self, pid: int) -> None:
        start = _start_time(pid)
        if start is None:
            return
        with self._lock:
            pipe = self._pipe
            if pipe is None or self.proc is None or self.proc.poll() is not None:
                pipe = self._start()
            try:
                os.write(pipe, f"{pid} {start}\n".encode())
            except OSError:  # the watchdog is gone: start another one and tell it again
                pipe = self._start()
                os.write(pipe, f"{pid} {start}\n".encode())

    def _start(self) -> int:
        """Start a watchdog; returns the write end of its pipe (also kept in ``_pipe``)."""
        if self._pipe is not None:
            os.close(self._pipe)
        read, write = os.pipe()  # both ends non-inheritable: only the watchdog gets ``read``
        try:
            root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
            env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, (root, os.environ.get("PYTHONPATH"))))}
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    "import sys; from server.launcher import _watchdog_main; sys.exit(_watchdog_main())",
                ],
                stdin=read,
                stdout=subprocess.DEVNULL,
                env=env,
                start_new_session=True,
            )
        finally:
            os.close(read)
        self._pipe = write
        return write


_WATCHDOG = _Watchdog()


_SS_PID = re.compile(r"pid=(\d+)")


# -- who holds a port ----------------------------------------------------------------------------
def _listening_inodes(port: int) -> set[str]:
    """Socket inodes of the TCP sockets listening on ``port`` (any address, IPv4 or IPv6)."""
    inodes: set[str] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as f:
                rows = f.read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            fields = row.split()
            if len(fields) > 9 and fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(fields[9])
    return inodes


def _command_line(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            text = " ".join(a.decode(errors="replace") for a in f.read().split(b"\0") if a)
    except OSError:
        return "?"
    text = " ".join(text.split())  # one line
    return text if len(text) <= 160 else text[:157] + "..."


def port_holders(port: int) -> list[int] | None:
    """Pids of the processes listening on TCP ``port``: None when nothing listens there, an empty
    list when something does but its process is not visible (another user's, another namespace)."""
    inodes = _listening_inodes(port)
    if not inodes:
        return None
    links = {f"socket:[{i}]" for i in inodes}
    pids: list[int] = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            fds = os.listdir(f"/proc/{entry}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(f"/proc/{entry}/fd/{fd}") in links:
                    pids.append(int(entry))
                    break
            except OSError:
                continue
    if not pids and shutil.which("ss"):
        try:
            out = subprocess.run(["ss", "-Hltnp", f"sport = :{port}"], capture_output=True, text=True, timeout=5).stdout
        except (OSError, subprocess.SubprocessError):
            out = ""
        pids = sorted({int(p) for p in _SS_PID.findall(out)})
    return pids


def port_holder(port: int) -> str | None:
    """Who listens on TCP ``port``: "pid N (command line)", "another process", or None (nobody)."""
    pids = port_holders(port)
    if pids is None:
        return None
    if not pids:
        return "another process (not visible to this user)"
    return "; ".join(f"pid {p} ({_command_line(p)})" for p in pids)


def port_taken(host: str, port: int) -> str | None:
    """None when ``host:port`` can be listened on; else who holds it (see :func:`port_holder`)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as servers do: TIME_WAIT is free
        try:
            s.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                return port_holder(port) or "another process"
            raise
    return None
