"""Issue 13, the launcher and `igbt demo` attacked the way it was found, with real processes:

- SIGKILL of the `igbt demo` parent left router, coordinator, emulators and UI running (parent 1),
  bound to their ports: now every child, and the children's children, go with it;
- a second demo found "Address already in use" for its router, carried on and joined the orphans,
  and moved its UI to the next port: now it refuses to start, naming the port and its holder;
- a child that closed its output was counted as ready: now that is a failed start.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from rig_runner import free_tcp_port

from agents.config import shipped_config
from agents.errors import IgbtError
from server.demo import start_rig
from server.launcher import Child, Launcher, _start_time, port_taken, wait_for

pytestmark = pytest.mark.system

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}


def _descendants(pid: int) -> dict[int, str]:
    """Every process below ``pid`` with its start time (pid reuse cannot fool the check)."""
    tree: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat", "rb") as f:
                    ppid = int(f.read().rsplit(b")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            tree.setdefault(ppid, []).append(int(entry))
    found: dict[int, str] = {}
    todo = [pid]
    while todo:
        for kid in tree.get(todo.pop(), ()):
            start = _start_time(kid)
            if start is not None:
                found[kid] = start
                todo.append(kid)
    return found


def _alive(procs: dict[int, str]) -> dict[int, str]:
    return {p: _command(p) for p, s in procs.items() if _start_time(p) == s}


def _command(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:120]
    except OSError:
        return "?"


class _Output:
    """A process's merged output, read in a thread; ``wait_for(text)`` blocks until it appears."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None  # stdout=PIPE
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, text: str, timeout_s: float) -> bool:
        return wait_for(
            lambda: any(text in line for line in self.lines) or self.proc.poll() is not None, timeout_s, poll_s=0.1
        ) and any(text in line for line in self.lines)

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


def _demo(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "server.cli", "demo", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=ENV,
        cwd=ROOT,
        start_new_session=True,
    )


def _kill_all(procs: dict[int, str]) -> None:
    for pid in _alive(procs):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


@pytest.mark.slow
def test_sigkill_of_the_demo_parent_takes_every_child_with_it_and_frees_the_ports():
    router_port, ui_port = free_tcp_port(), free_tcp_port()
    demo = _demo("--listen", f"tcp/127.0.0.1:{router_port}", "--ui-port", str(ui_port), "--duration", "600")
    out = _Output(demo)
    procs: dict[int, str] = {}
    try:
        assert out.wait_for("Ctrl+C stops everything", 120), f"the demo did not start:\n{out.text}"
        banner = [line for line in out.lines if " | " not in line]
        assert any(f"browser UI on http://127.0.0.1:{ui_port}" in line for line in banner), out.text
        assert any(f"router listening on tcp/127.0.0.1:{router_port} (pid" in line for line in banner), out.text
        procs = _descendants(demo.pid)
        commands = " ".join(_command(p) for p in procs)
        for kind in ("router", "coordinator", "emulate", "agent", " ui "):
            assert kind in commands, f"no {kind.strip()} among the demo's children: {commands}"
        assert port_taken("127.0.0.1", router_port) and port_taken("127.0.0.1", ui_port)
        os.kill(demo.pid, signal.SIGKILL)
        demo.wait(10)
        # Generous: the children leave the arms safe first (SIGTERM), the watchdog kills what is left.
        wait_for(lambda: not _alive(procs), 45.0, poll_s=0.2)
        assert not _alive(procs), f"left running after SIGKILL of the demo: {_alive(procs)}"
        assert port_taken("127.0.0.1", router_port) is None, "the router's port is still held"
        assert port_taken("127.0.0.1", ui_port) is None, "the UI's port is still held"
    finally:
        if demo.poll() is None:
            demo.kill()
        _kill_all(procs)


PARENT = textwrap.dedent("""
    import sys, threading, time
    from server.launcher import Child
    GRANDCHILD = ("import os, signal, subprocess, sys, time\\n"
                  "g = subprocess.Popen([sys.executable, '-c', 'import signal, time; "
                  "signal.signal(signal.SIGTERM, signal.SIG_IGN); time.sleep(300)'], start_new_session=True)\\n"
                  "print('ready', g.pid, flush=True)\\n"
                  "time.sleep(300)\\n")
    a = Child("a", [sys.executable, "-c", "import time; print('ready', flush=True); time.sleep(300)"],
              lambda l: l.startswith("ready"), echo=False)
    box = []
    t = threading.Thread(target=lambda: box.append(Child("b", [sys.executable, "-c", GRANDCHILD],
                                                         lambda l: l.startswith("ready"), echo=False)))
    t.start(); t.join()   # b was forked by a thread that is gone now
    a.wait_ready(60); box[0].wait_ready(60)
    print("pids", a.proc.pid, box[0].proc.pid, box[0].lines[0].split()[1], flush=True)
    time.sleep(300)
""")


def test_children_of_threads_and_grandchildren_that_ignore_sigterm_die_with_a_killed_parent():
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=ENV,
        cwd=ROOT,
        start_new_session=True,
    )
    out = _Output(parent)
    procs: dict[int, str] = {}
    try:
        assert out.wait_for("pids", 60), out.text
        pids = [int(p) for p in next(line for line in out.lines if line.startswith("pids")).split()[1:]]
        procs = {p: _start_time(p) for p in pids}
        time.sleep(0.5)
        # The thread that forked b has exited: b must not have been killed for it (PR_SET_PDEATHSIG
        # fires on the death of the forking *thread*).
        assert len(_alive(procs)) == 3, f"a child died with the thread that started it: {_alive(procs)}"
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        wait_for(lambda: not _alive(procs), 30.0, poll_s=0.2)
        assert not _alive(procs), f"left running after SIGKILL of their parent: {_alive(procs)}"
    finally:
        if parent.poll() is None:
            parent.kill()
        _kill_all(procs)


@pytest.fixture
def held_port():
    """A port this test process listens on, as an orphaned demo's router or UI would."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


def test_a_demo_refuses_to_start_on_a_taken_port_naming_it_and_its_holder(held_port):
    # Both at once (each refusal is a whole `igbt demo` start-up): the router's port taken, the UI's.
    demos = {
        "--listen": _demo(
            "--listen", f"tcp/127.0.0.1:{held_port}", "--ui-port", str(free_tcp_port()), "--duration", "5"
        ),
        "--ui-port": _demo(
            "--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--ui-port", str(held_port), "--duration", "5"
        ),
    }
    outs = {}
    try:
        for flag, demo in demos.items():
            outs[flag] = demo.communicate(timeout=90)[0]
    finally:
        for demo in demos.values():
            if demo.poll() is None:
                demo.kill()
    for flag, demo in demos.items():
        out = outs[flag]
        assert demo.returncode != 0, out
        error = [line for line in out.splitlines() if "error" in line]
        assert len(error) == 1, out
        assert f"port {held_port}" in error[0] and f"pid {os.getpid()}" in error[0], out
        assert flag in error[0], out
        assert " | " not in out, f"the demo started processes before it refused:\n{out}"


def test_a_router_that_cannot_bind_fails_the_start(held_port, tmp_path):
    """Past the port check (a port taken in between): the router exits, and the launch fails with
    its exit code and output instead of going on without a router of its own."""
    launcher = Launcher(echo=False)
    try:
        with pytest.raises(IgbtError, match=r"router failed to start: .*exit code 1") as exc:
            start_rig(launcher, str(shipped_config("xm430_pair")), f"tcp/127.0.0.1:{held_port}", None, str(tmp_path))
        assert "Address already in use" in str(exc.value)
        assert [k for k, _ in launcher.children] == ["router"], "it went on past the router"
    finally:
        launcher.stop()


def test_a_child_that_closes_its_output_before_its_ready_line_failed_to_start():
    closes = Child(
        "closes",
        [
            sys.executable,
            "-c",
            "import os, time; print('starting', flush=True); os.close(1); os.close(2); time.sleep(60)",
        ],
        lambda line: line == "ready",
        echo=False,
    )
    with pytest.raises(IgbtError, match="closes failed to start: it closed its output before its ready line") as exc:
        closes.wait_ready(60)
    assert "starting" in str(exc.value)
    assert closes.proc.poll() is not None, "the child that failed to start was left running"


def test_a_child_that_exits_before_its_ready_line_reports_its_exit_code_and_last_output():
    exits = Child(
        "exits",
        [sys.executable, "-c", "import sys; print('cannot open the bus', flush=True); sys.exit(3)"],
        lambda line: line == "ready",
        echo=False,
    )
    with pytest.raises(IgbtError, match=r"exits failed to start: .*\(exit code 3\)") as exc:
        exits.wait_ready(60)
    assert "cannot open the bus" in str(exc.value)
