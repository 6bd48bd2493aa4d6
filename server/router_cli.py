"""Run a Zenoh router: the meeting point of a rig's processes on one machine or a lab network.

Agents, the coordinator and UIs connect to it (--connect tcp/HOST:7447), so
that any of them can stop or restart without cutting the others off. It routes
only; it stores nothing. Multicast scouting stays off unless --scout is given.

Example:  igbt router --listen tcp/0.0.0.0:7447
"""

from __future__ import annotations

import argparse
import logging
import threading

import msgspec

from agents import zenoh_options
from agents.signals import install_stop_handlers, restore_handlers
from agents.zenoh_session import ZenohConfig, open_session

logger = logging.getLogger(__name__)


class RouterOptions(msgspec.Struct, frozen=True, kw_only=True):
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    scout: bool = False
    zenoh: zenoh_options.ZenohFlags = zenoh_options.ZenohFlags()
    """--connect (other routers), --zenoh-config, -o; the listen endpoints are ``listen``."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    zenoh_options.add_arguments(
        p,
        connect_help="another router to connect to (repeatable)",
        listen_help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)",
    )
    p.add_argument("--scout", action="store_true", help="enable multicast scouting on the network")


def run(args: argparse.Namespace) -> int:
    flags = zenoh_options.from_args(args)
    return main(
        RouterOptions(
            listen=flags.listen or RouterOptions().listen,
            scout=args.scout,
            zenoh=msgspec.structs.replace(flags, listen=()),
        )
    )


def main(opts: RouterOptions, stop: threading.Event | None = None) -> int:
    stop = stop or threading.Event()
    previous = install_stop_handlers(stop)
    cfg = zenoh_options.session_config(
        ZenohConfig(mode="router", listen=opts.listen, multicast_scouting=opts.scout), opts.zenoh
    )
    session = open_session(cfg)
    try:
        # The ready line (igbt demo, the experiment harness and the tests wait for it): on stdout.
        print(f"[router] Zenoh router listening on {', '.join(opts.listen)}", flush=True)
        exposed = any(e.split("/")[1].split(":")[0] not in ("127.0.0.1", "localhost", "[::1]") for e in opts.listen)
        if exposed and not opts.zenoh.config_file:
            logger.warning(
                "warning: reachable from the network without TLS or access control; anyone who "
                "can reach it can read the states and command the arms. Use --zenoh-config "
                "configs/zenoh/router-acl.json5 (mutual TLS + ACL, docs/security.md)"
            )
        elif exposed:
            logger.info(
                "reachable from the network with %s: only what that config's TLS and access control "
                "allow gets in (docs/security.md)",
                opts.zenoh.config_file,
            )
        stop.wait()
        return 0
    finally:
        session.close()
        restore_handlers(previous)
