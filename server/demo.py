"""Run a whole rig on this machine on emulated buses: emulators, agents, coordinator.

Everything talks over Zenoh on loopback through a Zenoh router listening on
tcp/127.0.0.1:7447 by default, so any Zenoh client on the machine can join (the
wire contract is public, docs/protocol.md). Prints what runs where, a one-line
status every second, and stops everything in the safe order on Ctrl+C.

Before it starts anything it checks that its ports (the router's, the UI's) are free and refuses
to start otherwise, naming the process that holds them; the banner prints the ports the router and
the UI really listen on.

Examples:
  igbt demo                          # the XM430 pair, IGBT
  igbt demo --rig xm430_pair --mode frbt --push 0.2 --duration 10
  igbt demo --rig aloha --push 0.8 --push-joint shoulder   # the left leader leans into the box
"""

from __future__ import annotations

import argparse
import re
import tempfile
import threading
import time
from pathlib import Path

import msgspec

from agents import cli_types, rig_clock
from agents import messages as wire
from agents.config import RigConfig, load_rig, shipped_config
from agents.errors import ConfigError, IgbtError
from agents.signals import install_stop_handlers, restore_handlers
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import Launcher, line_is, port_holder, port_holders, port_taken

AGENT_START_S = 120.0
"""How long an agent may take to start: more than its patience with a slow bus at first contact and
at arming (30 s each, agents/agent_cli.py) on a loaded machine."""
UI_HOST = "127.0.0.1"
"""Where `igbt ui` serves by default (and so where the demo's UI listens)."""
_UI_SERVING = re.compile(r"\[ui\] serving https?://\S+:(\d+)\b")


class DemoConfig(msgspec.Struct, frozen=True, kw_only=True):
    rig: str = "xm430_pair"
    config: str | None = None
    """A rig config file instead of a shipped rig."""
    listen: str = "tcp/127.0.0.1:7447"
    mode: str | None = None
    push_n_m: float | None = None
    """Push a joint of the first pair's emulated leader with this torque once running."""
    push_joint: str | None = None
    """That joint, by name (None: the first). The status line shows it too."""
    duration_s: float | None = None
    """Stop by itself after this long (None: until Ctrl+C)."""
    status_every_s: float = 1.0
    echo: bool = True
    ui: bool = True
    """Serve the browser UI (``igbt ui``) on 127.0.0.1:``ui_port``."""
    ui_port: int = 8080
    record: str | None = None
    """A dataset folder: also run `igbt record` on it, controlled from the UI's recording panel."""
    task: str = "teleoperation demo"


def start_rig(
    launcher: Launcher,
    config_path: str,
    listen: str,
    mode: str | None,
    link_dir: str,
    ui_port: int | None = None,
    record: str | None = None,
    task: str = "",
) -> dict:
    """Start the coordinator, one emulated bus and one agent per arm, then the UI (unless
    ``ui_port`` is None); return what runs where."""
    rig = load_rig(config_path)
    where = {}
    router = launcher.start(
        "router", "router", ["router", "--listen", listen], lambda line: "[router] Zenoh router listening" in line
    )
    router_port = endpoint_port(listen)
    if router_port is not None:
        holders = port_holders(router_port[1])
        if holders is None or (holders and router.proc.pid not in holders):
            held = port_holder(router_port[1]) or "nobody"
            raise IgbtError(
                f"the Zenoh router (pid {router.proc.pid}) says it listens on {listen}, but port "
                f"{router_port[1]} is held by {held}; stop that process or pick another port "
                "with --listen"
            )
    where["router"] = f"Zenoh router listening on {listen} (pid {router.proc.pid})"
    coord = ["coordinator", "--config", config_path, "--connect", listen] + (["--mode", mode] if mode else [])
    launcher.start("coordinator", "coordinator", coord, lambda line: "[coordinator] rig" in line)
    where["coordinator"] = f"gates and feedforward, mode {mode or rig.coordinator.mode}"
    links = {}
    for arm in rig.arms:
        link = str(Path(link_dir) / f"{arm}.pty")
        launcher.start(
            "emulate",
            f"emu-{arm}",
            ["emulate", "--config", config_path, "--arm", arm, "--link", link, "--connect", listen],
            line_is(link),
        )
        links[arm] = link
        where[f"emu-{arm}"] = f"emulated bus of {arm} on {link}"
    for arm in rig.arms:
        launcher.start(
            "agent",
            arm,
            ["agent", "--config", config_path, "--arm", arm, "--port", links[arm], "--connect", listen],
            lambda line: "agent of rig" in line,
            timeout_s=AGENT_START_S,
        )
        where[arm] = f"agent of {arm} ({rig.arm(arm).rate_hz:g} Hz) on {links[arm]}"
    if record is not None:
        launcher.start(
            "record",
            "record",
            [
                "record",
                "--config",
                config_path,
                "--dataset",
                record,
                "--task",
                task,
                "--start-idle",
                "--no-keyboard",
                "--connect",
                listen,
            ],
            lambda line: line.startswith("[record]") and "episodes so far" in line,
        )
        where["record"] = f"recorder into {record} (Record / Stop in the UI)"
    if ui_port is not None:
        ui = launcher.start(
            "ui",
            "ui",
            ["ui", "--config", config_path, "--port", str(ui_port), "--connect", listen],
            lambda line: line.startswith("[ui] serving"),
        )
        served = next((m for m in map(_UI_SERVING.search, ui.lines) if m), None)
        bound = int(served.group(1)) if served else ui_port
        if bound != ui_port:
            held = port_holder(ui_port) or "another process"
            raise IgbtError(
                f"port {ui_port} of the browser UI was taken (by {held}) while the demo started, "
                f"and the UI moved to {bound}; stop that process or pick a free one with --ui-port"
            )
        where["ui"] = f"browser UI on http://{UI_HOST}:{bound}"
    return where


class StatusPrinter:
    """Subscribes to the coordinator's status and the states; prints one line on demand."""

    def __init__(self, rig_name: str, listen: str, joint: int = 0) -> None:
        self.joint = joint
        """The joint the status line shows (its index in every arm of the pairs)."""
        self.session = open_session(ZenohConfig(mode="client", connect=(listen,)))
        self.status: wire.CoordinatorStatus | None = None
        self.states: dict[str, wire.ArmState] = {}
        dec = wire.WireDecoder(wire.CoordinatorStatus)
        sdec = wire.WireDecoder(wire.ArmState)
        self._subs = [
            self.session.declare_subscriber(
                wire.key(rig_name, "coordinator", "status"),
                lambda s: setattr(self, "status", dec.try_decode(s.payload.to_bytes())),
            ),
            self.session.declare_subscriber(wire.key(rig_name, "*", "state"), self._on_state),
        ]
        self._sdec = sdec
        self.rig_name = rig_name

    def _on_state(self, sample) -> None:
        msg = self._sdec.try_decode(sample.payload.to_bytes())
        if msg is not None:
            self.states[msg.arm] = msg

    def line(self) -> str:
        st = self.status
        if st is None:
            return "waiting for the coordinator's status..."
        j = self.joint
        parts = [f"{st.mode.upper()}", f"{st.rate_hz:.0f} cmd/s"]
        for arm, s in sorted(self.states.items()):
            if j < len(s.q_rad):
                parts.append(
                    f"{arm} q={s.q_rad[j]:+.3f} i={s.current_a[j]:+.3f} A {s.tick_rate_hz:.0f} Hz"
                    + (" HOLD" if s.holding else "")
                )
        for p in st.pairs:
            if j < len(p.gate_a):
                parts.append(f"gate={p.gate_a[j]:.3f} A" + (f" (off: {p.reason})" if p.gated_off else ""))
        return " | ".join(parts)

    def push(self, arm: str, n_joints: int, torque_n_m: float) -> None:
        torques = [0.0] * n_joints
        torques[self.joint] = torque_n_m
        self.session.put(
            wire.key(self.rig_name, arm, "sim", "operator"),
            wire.encode(wire.SimOperatorInput(seq=1, stamp_ns=rig_clock.now_ns(), arm=arm, torque_n_m=torques)),
        )

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


def watched_joint(rig: RigConfig, name: str | None) -> int:
    """Index of the joint ``name`` of the first pair's leader (0 for None); a clear error otherwise."""
    leader = rig.arm(rig.pairs[0].leader)
    if name is None:
        return 0
    if name not in leader.joint_names:
        raise ConfigError(
            f"--push-joint {name!r}: the leader {rig.pairs[0].leader!r} of rig {rig.name!r} has no "
            f"such joint; valid: {', '.join(leader.joint_names)}"
        )
    return leader.joint_names.index(name)


def endpoint_port(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a TCP-based Zenoh endpoint such as ``tcp/127.0.0.1:7447`` (None otherwise)."""
    m = re.fullmatch(r"(?:tcp|tls|quic|ws)/\[?([^\]]*?)\]?:(\d+)(?:[#?].*)?", endpoint.strip())
    if m is None or not 0 < int(m.group(2)) < 65536:
        return None
    host = m.group(1)
    return ("127.0.0.1" if host == "localhost" else host), int(m.group(2))


def check_ports(config: DemoConfig) -> None:
    """Refuse to start (ConfigError naming the port, who holds it and what to do) when a port the
    demo listens on is taken: a second demo must not join an orphaned router or move its UI."""
    wanted = []
    router = endpoint_port(config.listen)
    if router is not None:
        wanted.append((router[0], router[1], "the Zenoh router's", f"--listen tcp/{router[0]}:PORT"))
    if config.ui:
        if not 0 < config.ui_port < 65536:
            raise ConfigError(f"--ui-port {config.ui_port} is not a TCP port; give one in 1..65535")
        if router is not None and config.ui_port == router[1]:
            raise ConfigError(f"--ui-port {config.ui_port} is the Zenoh router's port too; pick another one")
        wanted.append((UI_HOST, config.ui_port, "the browser UI's", "--ui-port PORT"))
    for host, port, what, flag in wanted:
        try:
            holder = port_taken(host, port)
        except OSError as exc:
            raise ConfigError(
                f"cannot listen on {host}:{port} ({what} port): {exc}; pick another with {flag}"
            ) from None
        if holder is not None:
            pids = port_holders(port) or []
            how = f"`kill {' '.join(map(str, pids))}`" if pids else f"find it with `ss -ltnp 'sport = :{port}'`"
            raise ConfigError(
                f"port {port} ({what}) is already taken by {holder}; stop that process ({how}; "
                f"a demo left behind?) or pick another port with {flag}"
            )


def main(config: DemoConfig, stop: threading.Event | None = None) -> int:
    config_path = str(config.config or shipped_config(config.rig))
    rig = load_rig(config_path)
    joint = watched_joint(rig, config.push_joint)
    check_ports(config)
    stop = stop or threading.Event()
    previous = install_stop_handlers(stop)
    launcher = Launcher(echo=config.echo)
    printer = None
    try:
        with tempfile.TemporaryDirectory(prefix="igbt-demo-") as link_dir:
            where = start_rig(
                launcher,
                config_path,
                config.listen,
                config.mode,
                link_dir,
                config.ui_port if config.ui else None,
                config.record,
                config.task,
            )
            print(f"\nigbt demo: rig {rig.name!r} on emulated buses, Zenoh on {config.listen}")
            for name, what in where.items():
                print(f"  {name:>12}: {what}")
            print("  Ctrl+C stops everything (agents first, so the arms are left safe)\n", flush=True)
            printer = StatusPrinter(rig.name, config.listen, joint)
            if config.push_n_m:
                leader = next(p.leader for p in rig.pairs)
                printer.push(leader, rig.arm(leader).n_joints, config.push_n_m)
            t_end = None if config.duration_s is None else time.monotonic() + config.duration_s
            while not stop.wait(config.status_every_s):
                dead = launcher.dead()
                if dead:
                    print(f"igbt demo: {dead[0].name} exited ({dead[0].proc.returncode}); stopping the rest")
                    return 1
                print(printer.line(), flush=True)
                if t_end is not None and time.monotonic() >= t_end:
                    break
            return 0
    finally:
        if printer is not None:
            printer.close()
        codes = launcher.stop()
        if codes:
            print("igbt demo: stopped " + ", ".join(f"{n} ({c})" for n, c in codes.items()), flush=True)
        restore_handlers(previous)


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = DemoConfig()
    p.add_argument("--rig", default=d.rig, help=f"shipped rig to run (default {d.rig})")
    p.add_argument("--config", type=cli_types.rig_config, help="a rig config file instead of a shipped rig")
    p.add_argument("--listen", default=d.listen, help=f"Zenoh endpoint of the coordinator (default {d.listen})")
    p.add_argument("--mode", choices=("spbt", "frbt", "igbt"), help="initial control mode")
    p.add_argument(
        "--push",
        type=float,
        dest="push_n_m",
        metavar="NM",
        help="push a joint of the first pair's emulated leader with this torque (N*m)",
    )
    p.add_argument(
        "--push-joint", metavar="NAME", help="the joint to push and to show in the status line (default: the first)"
    )
    p.add_argument("--duration", type=float, dest="duration_s", metavar="S", help="stop after S seconds")
    p.add_argument("--no-ui", action="store_false", dest="ui", help="do not start the browser UI")
    p.add_argument("--ui-port", type=int, default=d.ui_port, help=f"port of the browser UI (default {d.ui_port})")
    p.add_argument("--record", metavar="DATASET", help="also record demonstrations into DATASET (UI: Record / Stop)")
    p.add_argument("--task", default=d.task, help="task text of the recorded episodes")


def run(args: argparse.Namespace) -> int:
    return main(
        DemoConfig(
            rig=args.rig,
            config=args.config,
            listen=args.listen,
            mode=args.mode,
            push_n_m=args.push_n_m,
            push_joint=args.push_joint,
            duration_s=args.duration_s,
            ui=args.ui,
            ui_port=args.ui_port,
            record=args.record,
            task=args.task,
        )
    )
