"""One logging set-up for every process (agents/logs.py, set up by server/cli.py's guarded()).

The text format is the console the commands always printed (``[<process>] <message>``);
``--log-json`` gives one JSON object a line with time, level, process, logger and message (and the
exception's text); ``--log-level warning`` hides info; a real ``igbt`` child logs JSON on stderr;
the launcher passes the flags on to its children.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import pytest
from rig_runner import free_tcp_port

from agents import logs
from server import cli
from server.launcher import igbt_argv

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def fresh_logs():
    """Restore the logging set-up this process had (none) after a test that sets it up."""
    root = logging.getLogger()
    before = (
        list(root.handlers),
        root.level,
        dict(logs._state),
        {n: logging.getLogger(n).level for n in logs.OWN_LOGGERS},
    )
    yield
    if logs._handler is not None:
        root.removeHandler(logs._handler)
        logs._handler = None
    root.handlers[:] = before[0]
    root.setLevel(before[1])
    logs._state.clear()
    logs._state.update(before[2])
    for name, level in before[3].items():
        logging.getLogger(name).setLevel(level)
    logging.captureWarnings(False)


def _emit(capsys, *records: tuple[str, int, str]) -> list[str]:
    capsys.readouterr()
    for name, level, message in records:
        logging.getLogger(name).log(level, message)
    err = capsys.readouterr().err
    return err.splitlines()


@pytest.mark.parametrize("process", ["follower", "coordinator", "router", "ui", "record", "replay", "emulate-leader"])
def test_text_lines_are_the_process_in_brackets_then_the_message(process, capsys, fresh_logs):
    logs.setup(process, "info", json_lines=False)
    lines = _emit(
        capsys,
        ("agents.agent", logging.WARNING, "loop late by 1.40 ms at 250 Hz"),
        ("server.coordinator_cli", logging.INFO, "stopped; the agents' deadmen now hold the followers"),
    )
    assert lines == [
        f"[{process}] loop late by 1.40 ms at 250 Hz",
        f"[{process}] stopped; the agents' deadmen now hold the followers",
    ]


def test_the_process_name_is_the_command_or_the_arm():
    names = {}
    emulate = ["emulate", "--config", "configs/xm430_pair.toml", "--arm", "leader", "--link", "/tmp/x.pty"]
    for argv in (
        ["agent", "--config", "xm430_pair", "--arm", "follower"],
        ["router"],
        ["coordinator", "--config", "xm430_pair"],
        emulate,
        ["soak"],
    ):
        args = cli.build_parser(argv).parse_args(argv)
        names[argv[0]] = cli.process_name(args)
        assert args.log_level == "info" and args.log_json is False
    assert names == {
        "agent": "follower",
        "router": "router",
        "coordinator": "coordinator",
        "emulate": "emulate-leader",
        "soak": "soak",
    }


def test_json_lines_carry_time_level_process_logger_message_and_the_exception(capsys, fresh_logs):
    logs.setup("follower", "info", json_lines=True)
    capsys.readouterr()
    log = logging.getLogger("agents.agent")
    log.error("FAULT: %s", "BusCommunicationError: no status packet")
    try:
        raise RuntimeError("a bug in the loop")
    except RuntimeError:
        log.exception("internal error")
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2, lines  # the traceback is inside the second object, not lines of its own
    first, second = map(json.loads, lines)
    assert set(first) == {"time", "level", "process", "logger", "message"}
    assert first["level"] == "error" and first["process"] == "follower" and first["logger"] == "agents.agent"
    assert first["message"] == "FAULT: BusCommunicationError: no status packet"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z", first["time"]), first["time"]
    stamp = datetime.fromisoformat(first["time"].replace("Z", "+00:00"))
    assert abs(stamp.timestamp() - time.time()) < 60
    assert "RuntimeError: a bug in the loop" in second["exception"] and "Traceback" in second["exception"]


def test_warning_level_hides_info_and_debug_shows_debug(capsys, fresh_logs):
    logs.setup("router", "warning")
    lines = _emit(
        capsys,
        ("server.router_cli", logging.INFO, "an info line"),
        ("server.router_cli", logging.WARNING, "warning: reachable from the network"),
        ("server.router_cli", logging.DEBUG, "a debug line"),
    )
    assert lines == ["[router] warning: reachable from the network"]
    logs.setup("router", "debug")
    lines = _emit(
        capsys,
        ("server.router_cli", logging.DEBUG, "a debug line"),
        ("some.library", logging.INFO, "a library's chatter"),
        ("some.library", logging.WARNING, "a library's warning"),
    )
    assert lines == ["[router] a debug line", "[router] a library's warning"]


def test_set_up_again_replaces_the_handler_and_set_process_renames(capsys, fresh_logs):
    logs.setup("igbt")
    logs.setup("emulate")
    logs.set_process("emulate-follower")
    assert _emit(capsys, ("agents.x", logging.INFO, "one line")) == ["[emulate-follower] one line"]


def test_child_args_pass_the_set_up_on(fresh_logs):
    logs.setup("demo")
    assert logs.child_args() == []
    assert igbt_argv("router", "--listen", "tcp/127.0.0.1:7447")[-2:] == ["--listen", "tcp/127.0.0.1:7447"]
    logs.setup("demo", "warning", json_lines=True)
    assert logs.child_args() == ["--log-level", "warning", "--log-json"]
    assert igbt_argv("agent", "--arm", "follower")[3:] == [
        "agent",
        "--arm",
        "follower",
        "--log-level",
        "warning",
        "--log-json",
    ]
    assert igbt_argv("scan", "--port", "/dev/null")[3:] == ["scan", "--port", "/dev/null"]  # takes no log flags
    for argv in (
        igbt_argv("agent", "--config", "xm430_pair", "--arm", "follower"),
        igbt_argv("emulate", "--config", "configs/xm430_pair.toml", "--arm", "leader", "--link", "x.pty"),
    ):
        args = cli.build_parser(argv[3:]).parse_args(argv[3:])
        assert (args.log_level, args.log_json) == ("warning", True)


@pytest.mark.slow  # imports every command module
def test_every_long_running_command_takes_the_flags():
    for name in sorted(cli.LOGGED_COMMANDS):
        help_text = subprocess.run(
            [sys.executable, "-m", "server.cli", name, "--help"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        ).stdout
        assert "--log-level" in help_text and "--log-json" in help_text, name


def _wait_for_line(proc: subprocess.Popen, stream, text: str, timeout_s: float) -> list[str]:
    lines = []
    deadline = time.monotonic() + timeout_s
    os.set_blocking(stream.fileno(), False)
    while time.monotonic() < deadline:
        line = stream.readline()
        if line:
            lines.append(line.rstrip("\n"))
            if text in line:
                return lines
        elif proc.poll() is not None:
            break
        else:
            time.sleep(0.05)
    raise AssertionError(f"no {text!r} within {timeout_s:g} s: {lines}")


@pytest.mark.slow
def test_a_real_agent_logs_json_lines_on_stderr_and_its_ready_line_on_stdout():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "router", "--listen", endpoint, "--log-json"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    agent = None
    try:
        _wait_for_line(router, router.stdout, "[router] Zenoh router listening", 60)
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
                "--log-json",
                "--log-level",
                "info",
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        ready = _wait_for_line(agent, agent.stdout, "agent of rig 'xm430_pair'", 90)
        assert ready[-1].startswith("[follower] agent of rig"), ready
        agent.send_signal(signal.SIGTERM)
        _, err = agent.communicate(timeout=30)
    finally:
        for p in (agent, router):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait()
    assert agent.returncode == 0, err
    records = [json.loads(line) for line in err.splitlines() if line.strip()]
    assert records, "the agent logged nothing"
    for r in records:
        assert {"time", "level", "process", "logger", "message"} <= set(r), r
        assert r["process"] == "follower" and r["logger"].startswith(("agents.", "server.")), r
    shut = [r for r in records if r["message"].startswith("shut down: holding its present position")]
    assert shut and shut[0]["level"] == "info" and shut[0]["logger"] == "agents.agent", records


@pytest.mark.slow
@pytest.mark.system  # a whole demo: one rerun (tests/conftest.py)
def test_the_launcher_passes_the_flags_to_its_children():
    """`igbt demo --log-json --log-level warning`: every child's command line carries both flags
    (seen from the demo's own output: its children's JSON lines, prefixed by the launcher)."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    demo = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "demo",
            "--duration",
            "8",
            "--no-ui",
            "--listen",
            endpoint,
            "--log-json",
            "--log-level",
            "debug",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    out = demo.stdout + demo.stderr
    assert demo.returncode == 0, out[-3000:]
    children = {}
    for line in demo.stdout.splitlines():
        name, sep, rest = line.partition(" | ")
        if sep and rest.startswith("{"):
            record = json.loads(rest)
            children.setdefault(name.strip(), []).append(record)
    # At debug level every agent logs at least its shutdown; the coordinator its stop.
    assert {"leader", "follower", "coordinator"} <= set(children), out[-3000:]
    assert children["follower"][-1]["process"] == "follower"
    assert any(r["message"].startswith("stopped;") for r in children["coordinator"]), children["coordinator"]
