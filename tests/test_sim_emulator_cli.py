"""``igbt emulate``: the rig catalogue, the symlink, the one stdout line, clean shutdown."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler
from sim_port import SimPort

from agents.errors import ConfigError
from agents.sim.emulate_cli import EmulateConfig, main
from agents.sim.rigs import RIGS, get_rig

pytestmark = pytest.mark.slow  # real igbt emulate processes: not in make test-fast

ROOT = Path(__file__).resolve().parents[1]


def test_rig_catalogue() -> None:
    assert {"xm430_pair", "arm6"} <= set(RIGS)
    pair = get_rig("xm430_pair")
    assert set(pair.arms) == {"leader", "follower"}
    assert [(s.dxl_id, s.model) for s in pair.arm("follower").servos] == [(1, "XM430-W350")]
    assert [s.dxl_id for s in get_rig("arm6").arm("leader").servos] == [1, 2, 3, 4, 5, 6]
    with pytest.raises(ConfigError, match=r"built-in rigs: .*xm430_pair"):
        get_rig("nope")
    with pytest.raises(ConfigError, match="arms: leader, follower"):
        pair.arm("middle")


def test_main_serves_until_stopped_and_removes_the_link(tmp_path: Path, capsys) -> None:
    link = tmp_path / "follower"
    stop = threading.Event()
    cfg = EmulateConfig(rig="arm6", arm="follower", link=str(link), baud_rate_bps=1_000_000)
    t = threading.Thread(target=main, args=(cfg, stop))
    t.start()
    try:
        deadline = time.monotonic() + 5
        while not link.is_symlink() and time.monotonic() < deadline:
            time.sleep(0.01)
        port = SimPort(str(link))
        assert port.openPort() and port.setBaudRate(1_000_000)
        ph = PacketHandler(2.0)
        assert [ph.ping(port, i)[1] for i in (1, 6)] == [COMM_SUCCESS, COMM_SUCCESS]
        assert ph.ping(port, 7)[1] == COMM_RX_TIMEOUT
        port.closePort()
    finally:
        stop.set()
        t.join(5)
    assert not link.exists() and not link.is_symlink()
    assert capsys.readouterr().out.strip().splitlines() == [str(link)]


def test_link_over_a_regular_file_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("keep me")
    with pytest.raises(ConfigError, match="not a symlink"):
        main(EmulateConfig(rig="xm430_pair", arm="leader", link=str(f)))
    assert f.read_text() == "keep me"


def test_command_line_prints_one_line_and_cleans_up_on_sigterm(tmp_path: Path) -> None:
    link = tmp_path / "leader"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "server.cli",
            "emulate",
            "--rig",
            "xm430_pair",
            "--arm",
            "leader",
            "--link",
            str(link),
            "--edge-hz",
            "1000",
            "--wire-timing",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline().strip()
        assert line == str(link) and os.path.islink(line)
        port = SimPort(line)
        # --rig xm430_pair is the shipped config, whose buses run at 4 Mbps.
        assert port.openPort() and port.setBaudRate(4000000)
        assert PacketHandler(2.0).ping(port, 1) == (1020, COMM_SUCCESS, 0)
        port.closePort()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not link.is_symlink()
    assert proc.stdout.read() == ""


def test_command_line_reports_config_errors(tmp_path: Path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "emulate",
            "--rig",
            "bogus",
            "--arm",
            "leader",
            "--link",
            str(tmp_path / "x"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert res.returncode == 1
    assert "unknown rig 'bogus'" in res.stderr and "arm6" in res.stderr


def _start(tmp_path: Path, *args: str) -> tuple[subprocess.Popen, str]:
    link = tmp_path / "bus"
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "emulate", *args, "--link", str(link)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline().strip()
    assert line == str(link), proc.stderr.read() if proc.stderr else ""
    return proc, line


def _stop(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    return err


def test_baud_overrides_a_rig_config_and_the_lines_say_so(tmp_path: Path) -> None:
    proc, path = _start(tmp_path, "--rig", "xm430_pair", "--arm", "follower", "--baud", "1000000")
    try:
        port = SimPort(path)
        ph = PacketHandler(2.0)
        assert port.openPort() and port.setBaudRate(1_000_000)
        assert ph.ping(port, 1) == (1020, COMM_SUCCESS, 0)
        assert port.setBaudRate(4_000_000)  # the config's baud: no longer served
        assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
        port.closePort()
        err = _stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    start, *_, summary = err.strip().splitlines()
    assert "IDs 1 at 1000000 bps (--baud; the config says 4000000: the agent must use 1000000 too" in start
    assert "served 2 packets, 1 answers (read to written: median" in summary
    assert "1 packets at a wrong baud" in summary


def test_a_rig_config_serves_at_its_baud_and_prints_a_summary(tmp_path: Path) -> None:
    proc, path = _start(tmp_path, "--rig", "xm430_pair", "--arm", "leader")
    try:
        port = SimPort(path)
        assert port.openPort() and port.setBaudRate(4_000_000)
        assert PacketHandler(2.0).ping(port, 1)[1] == COMM_SUCCESS
        port.closePort()
        err = _stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    start, *_, summary = err.strip().splitlines()
    assert "IDs 1 at 4000000 bps;" in start and "config says" not in start
    assert summary.startswith("igbt emulate: served 1 packets, 1 answers (read to written: median ")
    assert "% over 2 ms); physics " in summary


def test_a_built_in_bus_names_its_baud_and_prints_a_summary(tmp_path: Path) -> None:
    proc, path = _start(tmp_path, "--rig", "arm6", "--arm", "leader")
    try:
        port = SimPort(path)
        assert port.openPort() and port.setBaudRate(57600)
        assert PacketHandler(2.0).ping(port, 6)[1] == COMM_SUCCESS
        port.closePort()
        err = _stop(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    start, *_, summary = err.strip().splitlines()
    assert "IDs 1, 2, 3, 4, 5, 6 at 57600 bps" in start
    assert summary.startswith("igbt emulate: served 1 packets, 1 answers (read to written: median ")
    assert "% over 2 ms); physics " in summary


def test_help_shows_the_real_defaults() -> None:
    res = subprocess.run(
        [sys.executable, "-m", "server.cli", "emulate", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert res.returncode == 0
    text = " ".join(res.stdout.split())
    assert "(default: the rig config's bus baud, e.g. 1000000 for koch; 57600 on a built-in bus)" in text
    assert "overrides a config's" in text
    assert "(default: the rig config's sim.edge_rate_hz, e.g. 500 for koch; 2000 on a built-in bus)" in text
    assert "default 57600" not in text


def test_a_baud_no_servo_has_is_refused(tmp_path: Path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "emulate",
            "--rig",
            "xm430_pair",
            "--arm",
            "leader",
            "--link",
            str(tmp_path / "x"),
            "--baud",
            "12345",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert res.returncode == 1
    assert "--baud 12345 is not a Dynamixel baud rate" in res.stderr and "1000000" in res.stderr
    assert not (tmp_path / "x").exists()
