"""Run the agent of one arm: own its Dynamixel bus, publish its state, apply commands.

With --sim the arm's emulated bus (agents/sim) is started in a child process on
a pty and opened through dynamixel-sdk, the same code path as hardware.
--port points the agent at another device (a real /dev/ttyUSB*, or an
emulator started with `igbt emulate`). Ctrl+C or SIGTERM shuts down safely:
the follower holds or parks per config, the leader's torque goes off.

Example:  igbt agent --config configs/xm430_pair.toml --arm follower --sim
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading

import msgspec

from agents import cli_types, clock_sync, logs, zenoh_options
from agents.agent import Agent
from agents.calibration import calibrated_bus_config
from agents.config import load_rig
from agents.dynamixel.bus import DynamixelBus
from agents.errors import IgbtError
from agents.signals import install_stop_handlers, restore_handlers
from agents.zenoh_session import open_session

logger = logging.getLogger(__name__)


class AgentOptions(msgspec.Struct, frozen=True, kw_only=True):
    config: str
    arm: str
    sim: bool = False
    port: str | None = None
    zenoh: zenoh_options.ZenohFlags = zenoh_options.ZenohFlags()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        required=True,
        type=cli_types.rig_config,
        help="rig config file, or a shipped rig's name (e.g. xm430_pair)",
    )
    p.add_argument("--arm", required=True, help="which arm of the rig this agent owns")
    p.add_argument("--sim", action="store_true", help="start and use the arm's emulated bus")
    p.add_argument("--port", help="serial device to use instead of the config's")
    zenoh_options.add_arguments(p)


def run(args: argparse.Namespace) -> int:
    return main(
        AgentOptions(
            config=args.config, arm=args.arm, sim=args.sim, port=args.port, zenoh=zenoh_options.from_args(args)
        )
    )


class EmulatorProcess:
    """``igbt emulate`` for one arm in a child process; the pty path is a symlink it creates."""

    def __init__(self, config_path: str, arm: str) -> None:
        self.link = os.path.join(tempfile.mkdtemp(prefix="igbt-emu-"), f"{arm}.pty")
        cmd = [
            sys.executable,
            "-m",
            "server.cli",
            "emulate",
            "--config",
            config_path,
            "--arm",
            arm,
            "--link",
            self.link,
            *logs.child_args(),
        ]
        # Its own session: a Ctrl+C at the terminal reaches the agent, which stops the emulator
        # only after it has left the arm safe.
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True
        )
        assert self.proc.stdout is not None  # stdout=PIPE
        line = self.proc.stdout.readline()
        if not line or not os.path.lexists(self.link):
            err = "see `igbt emulate --config ... --arm ...` run by hand for its error"
            self.stop()
            raise IgbtError(f"the emulator for arm {arm!r} did not start: {err.strip() or line.strip()}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


FIRST_CONTACT_S = 30.0
"""How long the agent keeps trying a bus that answers late or garbled before it gives up."""


def main(opts: AgentOptions, stop: threading.Event | None = None) -> int:
    rig = load_rig(opts.config)
    arm = rig.arm(opts.arm)
    stop = stop or threading.Event()
    emulator = EmulatorProcess(rig.path, opts.arm) if opts.sim else None
    port = emulator.link if emulator else (opts.port or arm.bus.port)
    # Real hardware needs a fresh calibration (igbt calibrate); --sim and pty ports need none.
    bus = DynamixelBus(
        calibrated_bus_config(rig, opts.arm, msgspec.structs.replace(arm.bus, port=port), emulated=opts.sim or None)
    )
    session = agent = clock = None
    previous = install_stop_handlers(
        stop, on_repeat=lambda: logger.warning("already shutting down; the arm is being left safe, please wait")
    )
    try:
        # Checks IDs, models and firmware; names the port and the missing motors. A slow bus (a
        # loaded machine: late, garbled answers) is tried again with backoff, a silent one briefly.
        bus.connect(patience_s=FIRST_CONTACT_S, stop=stop)
        session = open_session(zenoh_options.session_config(rig.zenoh, opts.zenoh))
        clock = clock_sync.start_client(session, rig.name)  # rig time from the coordinator's clock
        agent = Agent(rig, opts.arm, session, bus)
        # The arming too (mode, Goal = Present, torque on: idempotent) goes through a slow bus.
        bus.patiently("arming", agent.arm_motors, patience_s=FIRST_CONTACT_S, stop=stop)
        # The ready line (igbt demo, the experiment harness and the tests wait for it): on stdout.
        print(
            f"[{opts.arm}] agent of rig {rig.name!r}: {arm.n_joints} joints on {port} at "
            f"{arm.rate_hz:g} Hz; publishing {agent._pub.key_expr}",
            flush=True,
        )
        agent.run(stop)
        return 1 if agent.fault else 0
    finally:
        if agent is not None:
            agent.shutdown()
        else:
            bus.close()
        if clock is not None:
            clock.close()
        if session is not None:
            session.close()
        if emulator is not None:
            emulator.stop()
        restore_handlers(previous)
