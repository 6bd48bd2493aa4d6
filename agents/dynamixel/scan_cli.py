"""List the motors on a Dynamixel bus as a table: ID, model, firmware, mode, torque, hardware errors.

Pings each ID in --ids at --baud. When nothing answers it tries the other baud
rates and says which one the motors use.

Examples:
  igbt scan --port /dev/ttyUSB0
  igbt scan --port /dev/serial/by-id/usb-FTDI_USB__-__Serial_Converter_FT1234-if00-port0 --baud 1000000 --ids 1-6
"""

from __future__ import annotations

import argparse
import sys
from typing import TextIO

import msgspec

from agents.dynamixel import probe
from agents.dynamixel.config import ErrorBudget
from agents.dynamixel.modes import OperatingMode
from agents.dynamixel.port import open_port
from agents.dynamixel.transport import Transport
from agents.errors import ConfigError


class ScanConfig(msgspec.Struct, frozen=True, kw_only=True):
    """What `igbt scan` looks at."""

    port: str
    baud_rate_bps: int = 57600
    ids: tuple[int, ...] = tuple(range(1, 21))
    probe_other_baud_rates: bool = True


def parse_ids(text: str) -> tuple[int, ...]:
    """ "1-20", "1,3,7-9" or "all" (0-252) -> sorted unique IDs."""
    if text.strip().lower() == "all":
        return tuple(range(253))
    out: set[int] = set()
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                out.update(range(lo, hi + 1))
            elif part:
                out.add(int(part))
    except ValueError:
        raise ConfigError(f"--ids {text!r}: use a list like 1-20, 1,3,7-9 or all") from None
    bad = sorted(i for i in out if not 0 <= i <= 252)
    if bad or not out:
        raise ConfigError(f"--ids {text!r}: Dynamixel IDs are 0..252 (got {bad or 'none'})")
    return tuple(sorted(out))


def add_common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyUSB0 or a pty")
    parser.add_argument("--baud", type=int, default=57600, help="baud rate in bps (default 57600, the factory setting)")
    parser.add_argument("--ids", default="1-20", help="IDs to ping: 1-20 (default), 1,3,5-7 or all")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser)


def run(args: argparse.Namespace) -> int:
    return main(ScanConfig(port=args.port, baud_rate_bps=args.baud, ids=parse_ids(args.ids)))


def mode_name(value: int | None) -> str:
    if value is None:
        return "?"
    try:
        return f"{value} {OperatingMode(value).name.lower().replace('_', '-')}"
    except ValueError:
        return f"{value} (unknown)"


def format_table(infos: list[probe.MotorInfo]) -> str:
    """Aligned text table of the motors found."""
    head = ("ID", "MODEL", "MODEL NO", "FIRMWARE", "MODE", "TORQUE", "HARDWARE ERRORS")
    rows = [head] + [
        (
            str(i.dxl_id),
            i.model or "unknown",
            str(i.model_number),
            "?" if i.firmware is None else str(i.firmware),
            mode_name(i.operating_mode),
            "?" if i.torque_enabled is None else ("on" if i.torque_enabled else "off"),
            i.hardware_error_text,
        )
        for i in infos
    ]
    widths = [max(len(r[c]) for r in rows) for c in range(len(head))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip() for r in rows)


def main(config: ScanConfig, out: TextIO | None = None) -> int:
    """Scan the bus and print the table; 0 when at least one motor answered."""
    out = out or sys.stdout
    port = open_port(config.port, config.baud_rate_bps)
    try:
        tx = Transport(port, config.port, ErrorBudget())
        found = probe.ping_ids(tx, config.ids)
        if not found:
            print(
                f"no motor answers on {config.port} at {config.baud_rate_bps} bps (IDs {_id_range(config.ids)}).",
                file=out,
            )
            if config.probe_other_baud_rates:
                answering = probe.probe_baud_rates(tx, config.ids, config.baud_rate_bps)
                if answering:
                    best = max(answering, key=lambda b: len(answering[b]))
                    print(
                        f"But {probe.describe_answering(answering)}: run `igbt scan --port "
                        f"{config.port} --baud {best}`.",
                        file=out,
                    )
                    return 1
            print(
                "Nothing answers at any baud rate either: check the motors' power supply, the "
                "daisy-chain cable to the adapter, and that --port is the adapter "
                "(`igbt doctor --port PORT`).",
                file=out,
            )
            return 1
        infos = [probe.read_motor_info(tx, i, m) for i, m in sorted(found.items())]
        print(f"{len(infos)} motor(s) on {config.port} at {config.baud_rate_bps} bps:", file=out)
        print(format_table(infos), file=out)
        return 0
    finally:
        port.closePort()


def _id_range(ids: tuple[int, ...]) -> str:
    if ids == tuple(range(ids[0], ids[-1] + 1)):
        return f"{ids[0]}-{ids[-1]}"
    return ",".join(map(str, ids))
