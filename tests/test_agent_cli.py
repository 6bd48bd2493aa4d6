"""`igbt agent --sim`: the agent starts its own emulated bus (`igbt emulate` in a child process),
runs, and leaves the arm safe on SIGTERM."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rig_runner import free_tcp_port

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent


def test_agent_with_sim_starts_its_emulator_and_shuts_down_holding() -> None:
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "router", "--listen", endpoint],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    agent = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "server.cli",
            "agent",
            "--config",
            "xm430_pair",
            "--arm",
            "follower",
            "--sim",
            "--connect",
            endpoint,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert agent.stdout is not None  # stdout=PIPE
    lines = []
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = agent.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "agent of rig 'xm430_pair'" in line:
                break
        assert any("agent of rig 'xm430_pair'" in x and ".pty" in x for x in lines), "".join(lines)
        agent.send_signal(signal.SIGTERM)
        rest, _ = agent.communicate(timeout=30)
        lines.append(rest)
    finally:
        for p in (agent, router):
            if p.poll() is None:
                p.kill()
                p.wait()
    text = "".join(lines)
    assert agent.returncode == 0, text
    assert "shut down: holding its present position" in text, text
    assert "Traceback" not in text, text
