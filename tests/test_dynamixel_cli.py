"""`igbt scan` and `igbt doctor` through server.cli.main against the emulator on a pty."""

from __future__ import annotations

import re

import pytest

from agents.dynamixel import doctor_cli, port
from agents.dynamixel.scan_cli import parse_ids
from agents.errors import ConfigError
from agents.sim.emulator import Emulator, ServoSpec
from server.cli import main as igbt

pytestmark = pytest.mark.slow  # real processes or long simulations: not in make test-fast


@pytest.fixture
def emu():
    servos = [
        ServoSpec(dxl_id=1, model="XM430-W350", joint_index=0),
        ServoSpec(dxl_id=3, model="XL330-M288", joint_index=1),
    ]
    with Emulator(servos, world=None, baud_rate_bps=57600) as e:
        yield e


def test_scan_lists_motors_as_an_aligned_table(emu, capsys):
    emu.faults.overload(3)
    rc = igbt(["scan", "--port", emu.port_path, "--ids", "1-4"])
    out = capsys.readouterr().out
    assert rc == 0
    lines = out.strip().splitlines()
    assert "2 motor(s)" in lines[0]
    header, row1, row3 = lines[1], lines[2], lines[3]
    assert header.split()[:3] == ["ID", "MODEL", "MODEL"]
    assert row1.split()[:4] == ["1", "XM430-W350", "1020", str(emu.read_register(1, "firmware_version"))]
    assert "3 position" in row1 and "off" in row1
    assert row3.startswith("3 ") and "XL330-M288" in row3 and "overload" in row3
    # aligned: the MODE column starts at the same offset in every row
    col = re.search(r"\bMODE\b", header).start()
    assert row1[col:].startswith("3 position") and row3[col:].startswith("3 position")


def test_scan_at_the_wrong_baud_names_the_rate_that_answers(emu, capsys):
    rc = igbt(["scan", "--port", emu.port_path, "--baud", "1000000", "--ids", "1-3"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "no motor answers" in out and "57600" in out and "--baud 57600" in out


def test_scan_missing_port_is_an_error_listing_devices(capsys):
    rc = igbt(["scan", "--port", "/dev/ttyUSB_absent_7"])
    err = capsys.readouterr().err
    assert rc == 1 and "does not exist" in err and "Serial devices present" in err


def test_doctor_reports_return_delay_and_fixes_it(emu, capsys):
    rc = igbt(["doctor", "--port", emu.port_path, "--ids", "1-3"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "pseudo-terminal" in out and "does not apply" in out
    assert "[FAIL] ID 1 (XM430-W350" in out and "Return Delay Time 250" in out
    assert "--fix-return-delay" in out
    rc = igbt(["doctor", "--port", emu.port_path, "--ids", "1-3", "--fix-return-delay"])
    out = capsys.readouterr().out
    assert emu.read_register(1, "return_delay_time") == 0
    assert emu.read_register(3, "return_delay_time") == 0
    assert rc == 0, out
    assert "No problems found." in out
    assert igbt(["doctor", "--port", emu.port_path, "--ids", "1-3"]) == 0


def test_doctor_reports_hardware_errors_and_old_firmware(emu, capsys):
    for i in (1, 3):
        emu.write_register(i, "return_delay_time", 0)
    emu.faults.overload(1)
    emu.write_register(3, "firmware_version", 40)
    rc = igbt(["doctor", "--port", emu.port_path, "--ids", "1-3"])
    out = capsys.readouterr().out
    assert rc == 1
    assert "hardware error overload" in out and "fix: remove the load" in out
    assert "firmware 40 predates Fast Sync Read" in out and "Dynamixel Wizard" in out
    assert "2 problem(s) found." in out
    assert "--reboot-faulted" in out
    rc = igbt(["doctor", "--port", emu.port_path, "--ids", "1", "--reboot-faulted"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "cleared by a reboot" in out and emu.read_register(1, "hardware_error_status") == 0


def test_doctor_wrong_baud_and_missing_device(emu, capsys):
    assert igbt(["doctor", "--port", emu.port_path, "--baud", "1000000", "--ids", "1-3"]) == 1
    out = capsys.readouterr().out
    assert "nothing answers at 1000000" in out and "57600" in out
    assert igbt(["doctor", "--port", "/dev/ttyUSB_absent_7"]) == 1
    assert "does not exist" in capsys.readouterr().out


def test_doctor_busy_port(emu, capsys):
    held = port.open_port(emu.port_path, 57600)
    try:
        assert igbt(["doctor", "--port", emu.port_path, "--ids", "1"]) == 1
    finally:
        held.closePort()
    assert "in use by another process" in capsys.readouterr().out


def test_latency_timer_check_reads_sysfs(tmp_path):
    dev = tmp_path / "ttyUSB0"
    dev.mkdir()
    (dev / "latency_timer").write_text("16\n")
    check = doctor_cli.check_latency_timer("/dev/ttyUSB0", str(tmp_path))
    assert check.status == "fail" and "16 ms" in check.what
    assert "echo 1 | sudo tee" in check.fix and 'ATTR{latency_timer}="1"' in check.fix
    (dev / "latency_timer").write_text("1\n")
    assert doctor_cli.check_latency_timer("/dev/ttyUSB0", str(tmp_path)).status == "ok"


def test_permission_fix_names_dialout_and_a_udev_rule():
    text = port.permission_fix("/dev/ttyUSB0")
    assert "sudo usermod -aG dialout" in text and 'MODE="0666"' in text


def test_parse_ids():
    assert parse_ids("1-3,7") == (1, 2, 3, 7)
    assert len(parse_ids("all")) == 253
    with pytest.raises(ConfigError):
        parse_ids("1-x")
    with pytest.raises(ConfigError):
        parse_ids("300")
