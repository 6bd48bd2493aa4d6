"""Check a serial port and the Dynamixel motors on it, and print the fix for every problem.

Checks: the device exists; this user may open it (dialout group / udev rule); the
USB latency timer is 1 ms (FTDI adapters such as the U2D2; not applicable to a pty
or a CDC-ACM adapter); the port is not held by another process; the motors answer
at --baud (else which rate they answer at); each motor's Return Delay Time is 0;
its firmware has Fast Sync Read; no hardware error is latched.
Exits 0 when every check passes, 1 when problems remain. --fix-return-delay writes
Return Delay Time = 0 to motors whose torque is off; --reboot-faulted reboots motors
with a latched hardware error and checks that it cleared.

Example:
  igbt doctor --port /dev/ttyUSB0 --baud 1000000
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import TextIO

import msgspec

from agents.dynamixel import hardware_errors, probe
from agents.dynamixel.config import ErrorBudget
from agents.dynamixel.errors import PortError
from agents.dynamixel.port import LATENCY_UDEV_RULE, is_pty, missing_device_message, open_port, permission_fix
from agents.dynamixel.scan_cli import add_common_arguments, parse_ids
from agents.dynamixel.table import get_model
from agents.dynamixel.transport import Transport


class DoctorConfig(msgspec.Struct, frozen=True, kw_only=True):
    """What `igbt doctor` checks."""

    port: str
    baud_rate_bps: int = 57600
    ids: tuple[int, ...] = tuple(range(1, 21))
    fix_return_delay: bool = False
    reboot_faulted: bool = False
    sysfs_root: str = "/sys/bus/usb-serial/devices"


class Check(msgspec.Struct, frozen=True):
    """One line of the report."""

    status: str  # "ok", "fail" or "n/a"
    what: str
    fix: str = ""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)
    parser.add_argument(
        "--fix-return-delay", action="store_true", help="write Return Delay Time = 0 to motors whose torque is off"
    )
    parser.add_argument(
        "--reboot-faulted",
        action="store_true",
        help="reboot motors with a latched hardware error, then check it cleared",
    )


def run(args: argparse.Namespace) -> int:
    return main(
        DoctorConfig(
            port=args.port,
            baud_rate_bps=args.baud,
            ids=parse_ids(args.ids),
            fix_return_delay=args.fix_return_delay,
            reboot_faulted=args.reboot_faulted,
        )
    )


def check_latency_timer(path: str, sysfs_root: str = "/sys/bus/usb-serial/devices") -> Check:
    """The FTDI latency timer of the adapter behind ``path`` (by-id links resolved)."""
    real = os.path.realpath(path)
    name = os.path.basename(real)
    if is_pty(real):
        return Check(
            "n/a", f"latency timer: {path} is a pseudo-terminal (an emulator); the USB latency timer does not apply"
        )
    if name.startswith("ttyACM"):
        return Check("n/a", f"latency timer: {real} is a CDC-ACM device, which has no latency timer")
    timer = os.path.join(sysfs_root, name, "latency_timer")
    try:
        with open(timer) as f:
            value = int(f.read().strip())
    except (OSError, ValueError):
        return Check(
            "n/a", f"latency timer: {timer} not found ({real} is not a USB-serial adapter with a latency timer)"
        )
    if value <= 1:
        return Check("ok", f"latency timer: {value} ms ({timer})")
    return Check(
        "fail",
        f"latency timer: {value} ms on {name}; every reply waits up to that long",
        f"`echo 1 | sudo tee {timer}` now, and for good a udev rule "
        f"`{LATENCY_UDEV_RULE}` in /etc/udev/rules.d/99-dynamixel.rules",
    )


def _motor_checks(tx: Transport, config: DoctorConfig, found: dict[int, int]) -> list[Check]:
    checks: list[Check] = []
    for dxl_id, number in sorted(found.items()):
        info = probe.read_motor_info(tx, dxl_id, number)
        if info.model is None:
            checks.append(
                Check(
                    "fail",
                    f"ID {dxl_id}: model number {number} is not in the motor table",
                    "add the model to agents/dynamixel/table.py",
                )
            )
            continue
        model = get_model(info.model)
        label = f"ID {dxl_id} ({info.model}, firmware {info.firmware})"
        rdt = info.return_delay_time
        assert rdt is not None  # probe.py reads it from every model in the table
        if rdt == 0:
            checks.append(Check("ok", f"{label}: Return Delay Time 0"))
        elif config.fix_return_delay and not info.torque_enabled:
            r = model.reg("return_delay_time")
            tx.write(dxl_id, r.address, r.size, 0, what="fix Return Delay Time")
            checks.append(Check("ok", f"{label}: Return Delay Time was {rdt} ({2 * rdt} us), now 0 (fixed)"))
        else:
            how = (
                "turn its torque off first (EEPROM), then run `igbt doctor --port "
                f"{config.port} --baud {config.baud_rate_bps} --fix-return-delay`"
                if info.torque_enabled
                else f"`igbt doctor --port {config.port} --baud {config.baud_rate_bps} "
                "--fix-return-delay` (or Dynamixel Wizard 2.0: address 9 = 0)"
            )
            checks.append(
                Check(
                    "fail",
                    f"{label}: Return Delay Time {rdt} = {2 * rdt} us of dead time per reply (recommended 0)",
                    how,
                )
            )
        if info.firmware is not None and info.firmware >= model.fast_sync_read_min_firmware:
            checks.append(Check("ok", f"{label}: firmware has Fast Sync Read"))
        else:
            checks.append(
                Check(
                    "fail",
                    f"{label}: firmware {info.firmware} predates Fast Sync Read "
                    f"(needs >= {model.fast_sync_read_min_firmware}); the "
                    "driver falls back to the slower plain Sync Read",
                    "update the firmware with Dynamixel Wizard 2.0 (Tools > Firmware Update)",
                )
            )
        if info.hardware_error and config.reboot_faulted:
            names = hardware_errors.short_names(info.hardware_error)
            if _reboot(tx, dxl_id) == 0:
                checks.append(Check("ok", f"{label}: hardware error ({names}) cleared by a reboot"))
            else:
                checks.append(
                    Check(
                        "fail",
                        f"{label}: hardware error ({names}) is back after a reboot",
                        "power the motor off, remove the cause (see the error's fix above), power it on again",
                    )
                )
        elif info.hardware_error:
            for fault in hardware_errors.faults(f"ID {dxl_id}", dxl_id, info.hardware_error):
                checks.append(
                    Check(
                        "fail",
                        f"{label}: hardware error {fault.name}: {fault.meaning}",
                        f"{fault.fix}; `igbt doctor --port {config.port} --baud "
                        f"{config.baud_rate_bps} --reboot-faulted` reboots it",
                    )
                )
        else:
            checks.append(Check("ok", f"{label}: no hardware error"))
    return checks


def _reboot(tx: Transport, dxl_id: int, timeout_s: float = 2.0) -> int | None:
    """Reboot one motor, wait for it to answer again; its Hardware Error Status (None: gone)."""
    tx.reboot(dxl_id)
    deadline = time.monotonic() + timeout_s
    while tx.ping(dxl_id, retries=0) is None:
        if time.monotonic() > deadline:
            return None
    return tx.read(dxl_id, 70, 1, what="read Hardware Error Status")


def diagnose(config: DoctorConfig) -> list[Check]:
    """Run every check in order; stop early when the port cannot be used at all."""
    path = config.port
    if not os.path.exists(path):
        return [Check("fail", f"device: {path} does not exist", missing_device_message(path))]
    checks = [Check("ok", f"device: {path} exists" + (f" ({os.path.realpath(path)})" if os.path.islink(path) else ""))]
    if not os.access(path, os.R_OK | os.W_OK):
        return [*checks, Check("fail", f"permissions: this user may not open {path}", permission_fix(path))]
    checks.append(Check("ok", f"permissions: read/write on {path}"))
    checks.append(check_latency_timer(path, config.sysfs_root))
    try:
        port = open_port(path, config.baud_rate_bps)
    except PortError as exc:
        return [*checks, Check("fail", f"port: {path} cannot be opened", str(exc))]
    checks.append(Check("ok", f"port: {path} opens (exclusive lock)"))
    try:
        tx = Transport(port, path, ErrorBudget())
        found = probe.ping_ids(tx, config.ids)
        if not found:
            answering = probe.probe_baud_rates(tx, config.ids, config.baud_rate_bps)
            if answering:
                best = max(answering, key=lambda b: len(answering[b]))
                checks.append(
                    Check(
                        "fail",
                        f"baud rate: nothing answers at {config.baud_rate_bps} "
                        f"bps, but {probe.describe_answering(answering)}",
                        f"use --baud {best} here and baud_rate_bps = {best} in the "
                        "rig config (or change the motors' Baud Rate, address 8)",
                    )
                )
            else:
                checks.append(
                    Check(
                        "fail",
                        f"baud rate: no motor (IDs {config.ids[0]}-{config.ids[-1]}) answers at any baud rate",
                        "check the motors' power supply and the cable from the adapter "
                        "to the first motor; try --ids all",
                    )
                )
            return checks
        checks.append(
            Check("ok", f"baud rate: {len(found)} motor(s) answer at {config.baud_rate_bps} bps (IDs {sorted(found)})")
        )
        return checks + _motor_checks(tx, config, found)
    finally:
        port.closePort()


_TAGS = {"ok": "[ OK ]", "fail": "[FAIL]", "n/a": "[ -- ]"}


def main(config: DoctorConfig, out: TextIO | None = None) -> int:
    """Print the report; 1 when problems remain, else 0."""
    out = out or sys.stdout
    checks = diagnose(config)
    print(f"igbt doctor: {config.port} at {config.baud_rate_bps} bps", file=out)
    for c in checks:
        print(f"  {_TAGS[c.status]} {c.what}", file=out)
        if c.fix:
            print(f"         fix: {c.fix}", file=out)
    problems = sum(c.status == "fail" for c in checks)
    print(f"{problems} problem(s) found." if problems else "No problems found.", file=out)
    return 1 if problems else 0
