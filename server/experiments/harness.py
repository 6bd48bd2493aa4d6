"""Run a whole rig on this machine: the product's own processes over Zenoh on a free loopback port.

What runs where (the same layout as a real rig, with the buses emulated):

- ``igbt router`` listens on ``tcp/127.0.0.1:<free port>``; every other process
  connects to it, as a Zenoh *peer* that listens on loopback only (so peers
  also talk directly, one hop less) or, with ``zenoh_mode="client"``, as a
  client that talks through the router alone; nothing leaves loopback;
- ``igbt coordinator`` and one ``igbt agent`` per arm, as real subprocesses that
  read the rig config from a TOML file (:func:`write_rig`);
- the emulated buses (agents.sim.serve_arm: a pty per arm, physics behind it,
  the ``sim/operator`` and ``sim/world`` side channel) in threads of this
  process, or as ``igbt emulate --config`` subprocesses (``emulators="processes"``,
  off this process's GIL; their ground truth then comes at that command's 50 Hz);
- a :class:`RunRecorder` session that keeps every state, ground-truth world
  sample and coordinator status, and can push the virtual operator.

Experiments and benchmarks build a :class:`RigConfig` (usually a shipped one
changed with ``msgspec.structs.replace``) and run it with :class:`RigHarness`::

    with RigHarness(rig, mode="igbt") as h:
        h.recorder.push("leader", [0.1])
        time.sleep(3)
        states = h.recorder.states["follower"]
"""

from __future__ import annotations

import socket
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Literal

import msgspec

from agents import messages as wire
from agents.config import RigConfig, load_rig
from agents.errors import IgbtError
from agents.sim.serve_arm import ServeArmConfig, serve
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import Child, Launcher, igbt_argv, line_is

EmulatorPlacement = Literal["threads", "processes"]
LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
"""Where peers listen: loopback only, a port of the system's choosing."""


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_endpoint(port: int | None = None) -> str:
    return f"tcp/127.0.0.1:{port or free_tcp_port()}"


def can_renice(nice: int) -> bool:
    """Whether this process may start children at niceness ``nice`` (negative needs root/CAP_SYS_NICE)."""
    import os

    try:
        return nice >= os.nice(0) or os.geteuid() == 0
    except OSError:
        return False


# -- rig configs on disk -------------------------------------------------------------------------
def portable(rig: RigConfig) -> RigConfig:
    """``rig`` with every file path made absolute, so its TOML can be written anywhere."""
    arms = {}
    for name, arm in rig.arms.items():
        if arm.urdf is not None:
            arm = msgspec.structs.replace(arm, urdf=rig.resolve(arm.urdf))
        arms[name] = arm
    zenoh = rig.zenoh
    if zenoh.config_file:
        zenoh = msgspec.structs.replace(zenoh, config_file=rig.resolve(zenoh.config_file))
    return msgspec.structs.replace(rig, arms=arms, zenoh=zenoh)


def _drop_none(value):
    """TOML has no null: drop None entries (every None in a rig config is a field's default)."""
    if isinstance(value, dict):
        return {k: _drop_none(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_drop_none(v) for v in value]
    return value


def rig_toml(rig: RigConfig) -> bytes:
    """The TOML text of ``rig`` (paths made absolute, without the ``path`` field)."""
    raw = msgspec.to_builtins(portable(rig))
    raw.pop("path", None)
    return msgspec.toml.encode(_drop_none(raw))


def write_rig(rig: RigConfig, path: str | Path) -> RigConfig:
    """Write ``rig`` as TOML at ``path`` and read it back the way every child process will."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(rig_toml(rig))
    return load_rig(path)


# -- the observer ----------------------------------------------------------------------------------
class RunRecorder:
    """Every state, world sample and status of a rig, as received (with the receive time)."""

    def __init__(self, rig: RigConfig, endpoint: str) -> None:
        self.rig = rig
        self.session = open_session(ZenohConfig(mode="client", connect=(endpoint,)))
        self.states: dict[str, list[wire.ArmState]] = {a: [] for a in rig.arms}
        self.worlds: dict[str, list[wire.SimWorldState]] = {a: [] for a in rig.arms}
        self.statuses: list[wire.CoordinatorStatus] = []
        self.latest_state: dict[str, wire.ArmState] = {}
        self.latest_world: dict[str, wire.SimWorldState] = {}
        self.status: wire.CoordinatorStatus | None = None
        self.recording = False
        """Histories grow only while True; the latest values are always kept."""
        self._dec = (
            wire.WireDecoder(wire.ArmState),
            wire.WireDecoder(wire.SimWorldState),
            wire.WireDecoder(wire.CoordinatorStatus),
        )
        self._seq = 0
        name = rig.name
        self._subs = [
            self.session.declare_subscriber(wire.key(name, "*", "state"), self._on_state),
            self.session.declare_subscriber(wire.key(name, "*", "sim", "world"), self._on_world),
            self.session.declare_subscriber(wire.key(name, "coordinator", "status"), self._on_status),
        ]

    def _on_state(self, sample) -> None:
        m = self._dec[0].try_decode(sample.payload.to_bytes())
        if m is not None and m.arm in self.states:
            self.latest_state[m.arm] = m
            if self.recording:
                self.states[m.arm].append(m)

    def _on_world(self, sample) -> None:
        m = self._dec[1].try_decode(sample.payload.to_bytes())
        if m is not None and m.arm in self.worlds:
            self.latest_world[m.arm] = m
            if self.recording:
                self.worlds[m.arm].append(m)

    def _on_status(self, sample) -> None:
        m = self._dec[2].try_decode(sample.payload.to_bytes())
        if m is not None:
            self.status = m
            if self.recording:
                self.statuses.append(m)

    @property
    def rejected(self) -> dict[str, int]:
        """Messages this recorder could not decode, by reason."""
        out: dict[str, int] = {}
        for d in self._dec:
            out.update(d.counts)
        return out

    def start_recording(self) -> None:
        for states in self.states.values():
            states.clear()
        for worlds in self.worlds.values():
            worlds.clear()
        self.statuses.clear()
        self.recording = True

    def stop_recording(self) -> None:
        self.recording = False

    def _next(self) -> int:
        self._seq += 1
        return self._seq

    def push(self, arm: str, torque_n_m: list[float]) -> int:
        """Set the virtual operator's torque on an emulated arm; returns the send time (``time_ns``)."""
        stamp = time.time_ns()
        self.session.put(
            wire.key(self.rig.name, arm, "sim", "operator"),
            wire.encode(wire.SimOperatorInput(seq=self._next(), stamp_ns=stamp, arm=arm, torque_n_m=list(torque_n_m))),
        )
        return stamp

    def control(self, **fields) -> None:
        """A put on ``igbt/<rig>/control`` (mode, stop, alpha, beta, feedforward, torque)."""
        self.session.put(
            wire.key(self.rig.name, "control"),
            wire.encode(wire.ControlRequest(seq=self._next(), stamp_ns=time.time_ns(), **fields)),
        )

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()


# -- the harness ------------------------------------------------------------------------------------
class RigHarness:
    """Router, coordinator, emulated buses and agents of ``rig`` (see the module docstring).

    ``mode`` overrides the coordinator's initial mode. ``nice`` (default -10, when
    permitted) raises the scheduling priority of the agents, and 5 steps more that of
    the buses, the router and the coordinator (see :attr:`bus_nice`). Start-up waits until every
    pair is engaged (no pair gated off); any failure stops what was started and
    raises :class:`IgbtError` with the last output of the process that failed.
    """

    def __init__(
        self,
        rig: RigConfig,
        *,
        mode: str | None = None,
        endpoint: str | None = None,
        emulators: EmulatorPlacement = "threads",
        world_rate_hz: float = 100.0,
        echo: bool = False,
        start_timeout_s: float = 30.0,
        nice: int | None = -10,
        zenoh_mode: Literal["client", "peer"] = "peer",
        agent_endpoints: dict[str, str] | None = None,
    ) -> None:
        if emulators not in ("threads", "processes"):
            raise IgbtError(f"emulators={emulators!r} is not valid; use 'threads' or 'processes'")
        self.endpoint = endpoint or loopback_endpoint()
        self.mode = mode
        self.zenoh_mode = zenoh_mode
        self.agent_endpoints = dict(agent_endpoints or {})
        """Arms whose agent connects elsewhere (e.g. through a :class:`~server.experiments.delay_link.DelayLink`
        to the router), as a Zenoh client so that all its traffic takes that path."""
        self.emulators = emulators
        self.world_rate_hz = world_rate_hz
        self.start_timeout_s = start_timeout_s
        self.nice = nice if nice is not None and can_renice(nice) else None
        """Niceness of the agents (None: unchanged; the rest get :attr:`bus_nice`), like a robot's
        control processes: on a shared machine other work must not stall the loops."""
        self.launcher = Launcher(echo=echo)
        self._tmp = tempfile.TemporaryDirectory(prefix="igbt-rig-")
        self.config_path = Path(self._tmp.name) / f"{rig.name}.toml"
        self.rig = write_rig(rig, self.config_path)
        self.links: dict[str, str] = {}
        self._recorder: RunRecorder | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._closed = False
        self._started = False

    def _zenoh_config(self) -> ZenohConfig:
        if self.zenoh_mode == "client":
            return ZenohConfig(mode="client", connect=(self.endpoint,))
        return ZenohConfig(mode="peer", connect=(self.endpoint,), listen=(LOOPBACK_ANY_PORT,))

    def _zenoh_args(self) -> list[str]:
        if self.zenoh_mode == "client":
            return ["-o", 'mode:"client"']
        return ["-o", 'mode:"peer"', "--listen", LOOPBACK_ANY_PORT]

    @property
    def bus_nice(self) -> int | None:
        """The emulated buses, the router and the coordinator run 5 steps above the agents: real servos
        have CPUs of their own (a starved emulator answers late, which an agent rightly takes for a
        bus fault), and a starved message path delivers stale commands (the deadman trips)."""
        return None if self.nice is None else max(-20, self.nice - 5)

    def _launch(self, kind: str, name: str, args: list[str], ready: Callable[[str], bool]) -> Child:
        argv = igbt_argv(*args)
        # Agents are the busy loops (at a rate they may not reach): lowest, so that the buses and
        # the message path (router, coordinator) never starve behind them and commands stay fresh.
        nice = self.nice if kind == "agent" else self.bus_nice
        if nice is not None:
            argv = ["nice", "-n", str(nice), *argv]
        child = Child(name, argv, ready, echo=self.launcher.echo)
        self.launcher.children.append((kind, child))
        child.wait_ready(self.start_timeout_s)
        return child

    # start-up, step by step (each may be used alone, e.g. to start an agent late)
    def start_router(self) -> Child:
        return self._launch(
            "router", "router", ["router", "--listen", self.endpoint], lambda line: "Zenoh router listening" in line
        )

    def start_coordinator(self) -> Child:
        args = ["coordinator", "--config", str(self.config_path), "--connect", self.endpoint, *self._zenoh_args()]
        if self.mode:
            args += ["--mode", self.mode]
        return self._launch("coordinator", "coordinator", args, lambda line: "[coordinator] rig" in line)

    def start_emulator(self, arm: str) -> str:
        link = str(Path(self._tmp.name) / f"{arm}.pty")
        if self.emulators == "threads":
            up = threading.Event()
            cfg = ServeArmConfig(
                rig=self.rig, arm=arm, link=link, world_rate_hz=self.world_rate_hz, zenoh=self._zenoh_config()
            )
            t = threading.Thread(target=self._serve_thread, args=(cfg, up), name=f"bus-{arm}", daemon=True)
            t.start()
            self._threads.append(t)
            came_up = up.wait(self.start_timeout_s)
        else:
            self._launch(
                "emulate",
                f"bus-{arm}",
                ["emulate", "--config", str(self.config_path), "--arm", arm, "--link", link, "--connect", self.endpoint]
                + (["--listen", LOOPBACK_ANY_PORT] if self.zenoh_mode == "peer" else []),
                line_is(link),
            )
            came_up = True
        if not came_up:
            raise IgbtError(f"the emulated bus of arm {arm!r} did not come up within {self.start_timeout_s:g} s")
        self.links[arm] = link
        return link

    def _serve_thread(self, cfg: ServeArmConfig, up: threading.Event) -> None:
        if self.bus_nice is not None:
            import os

            try:  # Linux: per thread (the emulator's own thread inherits it)
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.bus_nice)
            except OSError:
                pass
        serve(cfg, self._stop, lambda *_: up.set())

    def start_agent(self, arm: str) -> Child:
        endpoint = self.agent_endpoints.get(arm, self.endpoint)
        zenoh_args = ["-o", 'mode:"client"'] if arm in self.agent_endpoints else self._zenoh_args()
        return self._launch(
            "agent",
            arm,
            [
                "agent",
                "--config",
                str(self.config_path),
                "--arm",
                arm,
                "--port",
                self.links[arm],
                "--connect",
                endpoint,
                *zenoh_args,
            ],
            lambda line: "agent of rig" in line,
        )

    def start(self) -> RigHarness:
        """Everything, in order; idempotent (a started harness is returned as it is)."""
        if self._started:
            return self
        self._started = True
        try:
            self.start_router()
            self.start_coordinator()
            for arm in self.rig.arms:
                self.start_emulator(arm)
            for arm in self.rig.arms:
                self.start_agent(arm)
            self._recorder = recorder = RunRecorder(self.rig, self.endpoint)
            deadline = time.monotonic() + self.start_timeout_s
            while not self.engaged():
                self.check_alive()  # an agent that died at start-up fails fast, with its output
                if time.monotonic() > deadline:
                    st = recorder.status
                    why = (
                        "no coordinator status"
                        if st is None
                        else "; ".join(f"{p.name}: {p.reason}" for p in st.pairs if p.gated_off)
                    )
                    raise IgbtError(f"the pairs of rig {self.rig.name!r} never engaged ({why}); {self.output_tail()}")
                time.sleep(0.05)
        except BaseException:
            self.stop()
            raise
        return self

    @property
    def recorder(self) -> RunRecorder:
        """The observer of the rig's messages, from :meth:`start` on."""
        if self._recorder is None:
            raise IgbtError("the rig harness is not started: no recorder yet")
        return self._recorder

    def engaged(self) -> bool:
        st = self._recorder.status if self._recorder else None
        return st is not None and not any(p.gated_off for p in st.pairs)

    def wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait for ``predicate``; on timeout (or a child's death) raise with the children's output."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return
            self.check_alive()
            time.sleep(0.02)
        if not predicate():
            raise IgbtError(f"timed out after {timeout_s:g} s waiting for {what}; {self.output_tail()}")

    def check_alive(self) -> None:
        dead = self.launcher.dead()
        if dead:
            c = dead[0]
            c.stop()  # already exited: this only collects the rest of its output
            raise IgbtError(
                f"{c.name} exited with code {c.proc.returncode}; its last output:\n" + "\n".join(c.lines[-15:])
            )

    def child(self, name: str) -> Child:
        return next(c for _, c in self.launcher.children if c.name == name)

    def output_tail(self, lines: int = 6) -> str:
        """The last lines of every child's output, for error messages."""
        parts = [f"{c.name}: " + " | ".join(c.lines[-lines:]) for _, c in self.launcher.children]
        return "last output: " + ("; ".join(parts) or "none")

    def stop(self) -> dict[str, int | None]:
        """Agents, coordinator, router (the launcher's safe order), then the buses; idempotent."""
        if self._closed:
            return {}
        self._closed = True
        if self._recorder is not None:
            self._recorder.close()
        codes = self.launcher.stop()
        self._stop.set()
        for t in self._threads:
            t.join(10)
        self._tmp.cleanup()
        return codes

    def __enter__(self) -> RigHarness:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
