"""Run the coordinator of a rig: gates, gravity feedforward and live mode switching.

Subscribes to every arm's state, publishes each arm's command per the mode
(SPBT, FRBT or IGBT), answers and obeys igbt/<rig>/control, and publishes
igbt/<rig>/coordinator/status at the configured rate.

Example:  igbt coordinator --config configs/xm430_pair.toml --listen tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import logging
import threading

import msgspec

from agents import cli_types, zenoh_options
from agents.config import load_rig
from agents.signals import install_stop_handlers, restore_handlers
from agents.zenoh_session import open_session
from server.coordinator import Coordinator

logger = logging.getLogger(__name__)


class CoordinatorOptions(msgspec.Struct, frozen=True, kw_only=True):
    config: str
    mode: str | None = None
    zenoh: zenoh_options.ZenohFlags = zenoh_options.ZenohFlags()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        required=True,
        type=cli_types.rig_config,
        help="rig config file, or a shipped rig's name (e.g. xm430_pair)",
    )
    p.add_argument("--mode", choices=("spbt", "frbt", "igbt"), help="initial mode (default: the config's)")
    zenoh_options.add_arguments(p)


def run(args: argparse.Namespace) -> int:
    return main(CoordinatorOptions(config=args.config, mode=args.mode, zenoh=zenoh_options.from_args(args)))


def main(opts: CoordinatorOptions, stop: threading.Event | None = None) -> int:
    rig = load_rig(opts.config)
    if opts.mode:
        rig = msgspec.structs.replace(rig, coordinator=msgspec.structs.replace(rig.coordinator, mode=opts.mode))
    stop = stop or threading.Event()
    previous = install_stop_handlers(stop)
    session = open_session(zenoh_options.session_config(rig.zenoh, opts.zenoh))
    coordinator = None
    try:
        coordinator = Coordinator(rig, session).start()
        pairs = ", ".join(f"{p.name}: {p.leader} -> {p.follower}" for p in rig.pairs)
        # The ready line (igbt demo, the experiment harness and the tests wait for it): on stdout.
        print(f"[coordinator] rig {rig.name!r} in {coordinator.mode.value.upper()} ({pairs})", flush=True)
        stop.wait()
        return 0
    finally:
        if coordinator is not None:
            coordinator.close()
        session.close()
        restore_handlers(previous)
        logger.info("stopped; the agents' deadmen now hold the followers and free the leaders")
