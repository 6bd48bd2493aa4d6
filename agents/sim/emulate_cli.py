"""Serve an emulated Dynamixel bus on a pty.

Emulates one arm of a rig as Protocol 2.0 servos with physics behind them, and
symlinks PATH to the pty so any dynamixel-sdk program can open it like
/dev/ttyUSB0. Prints one line with the path, runs until SIGINT or SIGTERM, then
removes the symlink.

The rig is a rig config (--config FILE, or --rig NAME for configs/NAME.toml):
its arm's servos, world (single link with obstacle, or the URDF arm) and
scripted operator. With --connect/--listen the emulator also joins Zenoh for the
virtual operator (igbt/<rig>/<arm>/sim/operator) and publishes its ground truth
(igbt/<rig>/<arm>/sim/world). A --rig name without a config falls back to the
built-in catalogue of bare buses (xm430_pair, arm6).

The servos answer at the rig config's bus baud (koch: 1000000, xm430_pair:
4000000 bps), or at 57600 bps on a built-in bus. --baud overrides it, rig configs
included; the start-up line says the baud the servos use and, when it differs
from the config's, that the agent must then use the same (igbt agent takes the
baud from the config's arms.ARM.bus.baud_rate_bps). On exit the command prints
what it served.

Example:  igbt emulate --rig xm430_pair --arm follower --link /tmp/follower
"""

from __future__ import annotations

import argparse
import os
import sys
import threading

import msgspec

from agents import cli_types, resources, zenoh_options
from agents.dynamixel.table import BAUD_RATES
from agents.errors import ConfigError
from agents.signals import install_stop_handlers, restore_handlers
from agents.sim.emulator import Emulator
from agents.sim.priority import DEFAULT_NICE, claim_cpu
from agents.sim.rigs import RIGS, get_rig

DEFAULT_BAUD = 57600
"""Baud of a built-in bus (no rig config): the servos' factory setting."""
DEFAULT_EDGE_HZ = 2000.0


class EmulateConfig(msgspec.Struct, frozen=True, kw_only=True):
    rig: str
    arm: str
    link: str
    baud_rate_bps: int = DEFAULT_BAUD
    wire_timing: bool = False
    edge_rate_hz: float = DEFAULT_EDGE_HZ


def served_summary(emu: Emulator) -> str:
    """The exit line: what the emulated bus served."""
    st = emu.stats
    p50, p99 = emu.answer_time_s(0.5), emu.answer_time_s(0.99)
    timing = (
        ""
        if p50 is None or p99 is None  # both None before the first answer
        else (
            f" (read to written: median {p50 * 1e3:.1f} ms, p99 {p99 * 1e3:.1f} ms, "
            f"{emu.answers_later_than(0.002) * 100:.2f} % over 2 ms)"
        )
    )
    return (
        f"igbt emulate: served {st['packets']} packets, {st['replies']} answers{timing}; "
        f"physics {emu.time_s:.1f} s, {st['skipped_steps']} steps skipped, {st['deferred_steps']} "
        f"due steps deferred behind answers; {st['ignored_wrong_baud']} packets at a wrong baud; "
        f"{emu.parser_dropped_bytes} stray bytes"
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    which = parser.add_mutually_exclusive_group(required=True)
    which.add_argument("--rig", help=f"shipped rig (configs/RIG.toml) or built-in bus ({', '.join(RIGS)})")
    which.add_argument("--config", type=cli_types.existing_file, help="a rig config file")
    parser.add_argument("--arm", required=True, help="arm of the rig, e.g. leader or follower")
    parser.add_argument("--link", required=True, help="path of the symlink to create for the pty")
    parser.add_argument(
        "--baud",
        type=cli_types.positive_int,
        default=None,
        help=f"the servos' baud rate in bps (default: the rig config's bus baud, e.g. 1000000 "
        f"for koch; {DEFAULT_BAUD} on a built-in bus); overrides a config's, and the "
        "agent must then use the same",
    )
    parser.add_argument("--wire-timing", action="store_true", help="pace answers like a real bus")
    parser.add_argument(
        "--nice",
        type=cli_types.int_range(-20, 19),
        default=DEFAULT_NICE,
        help=f"the emulator's nice value (default {DEFAULT_NICE}: a servo answers whatever the "
        "host does, so the emulator runs before ordinary work; needs root or CAP_SYS_NICE, "
        "else it keeps its own and says so)",
    )
    parser.add_argument(
        "--edge-hz",
        type=cli_types.positive_float,
        default=None,
        help=f"physics / edge controller rate (default: the rig config's sim.edge_rate_hz, "
        f"e.g. 500 for koch; {DEFAULT_EDGE_HZ:g} on a built-in bus)",
    )
    zenoh_options.add_arguments(
        parser,
        connect_help="rig configs: join Zenoh here for the virtual operator and ground truth",
        listen_help="rig configs: listen for Zenoh peers here",
        config_help="a Zenoh JSON5 config file (e.g. configs/zenoh/client-mtls.json5)",
    )


def _config_path(args: argparse.Namespace) -> str | None:
    if args.config:
        return args.config
    if args.rig in resources.shipped_rigs():  # a shipped rig config (agents/resources.py), else a built-in bus
        return str(resources.shipped_config(args.rig))
    return None


def run(args: argparse.Namespace) -> int:
    claim_cpu(args.nice)
    if args.baud is not None and args.baud not in BAUD_RATES.values():
        raise ConfigError(
            f"--baud {args.baud} is not a Dynamixel baud rate; use one of "
            f"{', '.join(str(b) for b in sorted(BAUD_RATES.values()))}"
        )
    path = _config_path(args)
    if path is not None:
        return serve_config(path, args)
    return main(
        EmulateConfig(
            rig=args.rig,
            arm=args.arm,
            link=args.link,
            baud_rate_bps=args.baud if args.baud is not None else DEFAULT_BAUD,
            wire_timing=args.wire_timing,
            edge_rate_hz=args.edge_hz if args.edge_hz is not None else DEFAULT_EDGE_HZ,
        )
    )


def serve_config(path: str, args: argparse.Namespace, stop: threading.Event | None = None) -> int:
    """Serve an arm of a rig config (see agents/sim/serve_arm.py) until SIGINT/SIGTERM."""
    from agents.config import load_rig
    from agents.sim.serve_arm import ServeArmConfig, serve

    rig = load_rig(path)
    arm = rig.arm(args.arm)
    config_baud = arm.bus.baud_rate_bps
    baud = args.baud if args.baud is not None else config_baud
    sim_overrides = {}
    if args.wire_timing:
        sim_overrides["wire_timing"] = True
    if args.edge_hz is not None:
        sim_overrides["edge_rate_hz"] = args.edge_hz
    if sim_overrides or baud != config_baud:
        arm = msgspec.structs.replace(
            arm,
            sim=msgspec.structs.replace(arm.sim, **sim_overrides),
            bus=msgspec.structs.replace(arm.bus, baud_rate_bps=baud),
        )
        rig = msgspec.structs.replace(rig, arms={**rig.arms, args.arm: arm})
    flags = zenoh_options.from_args(args)
    zenoh_cfg = zenoh_options.session_config(rig.zenoh, flags) if zenoh_options.given(flags) else None
    stop = stop or threading.Event()
    previous = install_stop_handlers(stop)

    def ready(link: str, pty: str) -> None:
        ids = ", ".join(str(j.dxl_id) for j in arm.bus.joints)
        differs = (
            f" (--baud; the config says {config_baud}: the agent must use {baud} too, "
            f"arms.{args.arm}.bus.baud_rate_bps)"
            if baud != config_baud
            else ""
        )
        print(link, flush=True)  # the one line on stdout: the path to open
        print(
            f"igbt emulate: {link} -> {pty} ({rig.name}/{args.arm}: IDs {ids} at {baud} bps{differs}; "
            f"world {arm.sim.world} at {arm.sim.edge_rate_hz:g} Hz{', Zenoh side channel' if zenoh_cfg else ''}); "
            "Ctrl-C to stop",
            file=sys.stderr,
            flush=True,
        )

    def done(emu: Emulator) -> None:
        print(served_summary(emu), file=sys.stderr, flush=True)

    try:
        return serve(ServeArmConfig(rig=rig, arm=args.arm, link=args.link, zenoh=zenoh_cfg), stop, ready, done)
    finally:
        restore_handlers(previous)


def main(config: EmulateConfig, stop: threading.Event | None = None) -> int:
    """Serve until SIGINT/SIGTERM (or ``stop`` is set); returns the exit code."""
    arm = get_rig(config.rig).arm(config.arm)
    link = os.path.abspath(config.link)
    if os.path.lexists(link) and not os.path.islink(link):
        raise ConfigError(f"--link {link} exists and is not a symlink; choose another path or remove it")
    stop = stop or threading.Event()
    emu = Emulator(
        list(arm.servos),
        baud_rate_bps=config.baud_rate_bps,
        wire_timing=config.wire_timing,
        edge_rate_hz=config.edge_rate_hz,
    )
    previous = install_stop_handlers(stop)
    try:
        with emu:
            if os.path.lexists(link):
                os.unlink(link)
            os.symlink(emu.port_path, link)
            ids = ", ".join(str(s.dxl_id) for s in arm.servos)
            print(link, flush=True)  # the one line on stdout: the path to open
            print(
                f"igbt emulate: {link} -> {emu.port_path} ({config.rig}/{config.arm}: IDs {ids} at "
                f"{config.baud_rate_bps} bps; built-in bus, no rig config; physics at "
                f"{config.edge_rate_hz:g} Hz); Ctrl-C to stop",
                file=sys.stderr,
                flush=True,
            )
            while not stop.wait(0.2):
                pass
        print(served_summary(emu), file=sys.stderr, flush=True)
    finally:
        if os.path.islink(link):
            os.unlink(link)
        restore_handlers(previous)
    return 0
