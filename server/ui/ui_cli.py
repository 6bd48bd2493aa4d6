"""Serve the browser UI of a rig: both arms in 3D, live traces, mode switching, STOP.

The UI is its own process: it reads the rig's telemetry over Zenoh and puts
control requests on igbt/<rig>/control; the control loop never waits on it.
It binds 127.0.0.1:8080 by default. The page has NO authentication: anyone who
can open it can move the arms, so use --host only on a network you trust.
Other web pages in the same browser cannot: only websockets from pages this UI
served (same Origin) and requests naming it (Host: localhost, 127.0.0.1, [::1],
this machine's name, --host, or a name given with --allow-host) are accepted.

Examples:
  igbt ui --config configs/xm430_pair.toml --connect tcp/127.0.0.1:7447
  igbt ui --config configs/xm430_pair.toml --port 8090 --place leader=0,0.2,0 --place follower=0,-0.2,0
"""

from __future__ import annotations

import argparse
import errno
import logging
import math
import os
import signal
import socket
import threading

import msgspec

from agents import cli_types, clock_sync, zenoh_options
from agents.config import load_rig
from agents.errors import ConfigError
from agents.zenoh_session import open_session
from server.ui.placement import Placement

logger = logging.getLogger(__name__)

LOOPBACK = ("127.0.0.1", "localhost", "::1")


class UiConfig(msgspec.Struct, frozen=True, kw_only=True):
    config: str
    host: str = "127.0.0.1"
    port: int = 8080
    placements: dict[str, Placement] = msgspec.field(default_factory=dict)
    zenoh: zenoh_options.ZenohFlags = zenoh_options.ZenohFlags()
    nice: int = 10
    """Lower CPU priority (os.nice increment): on a small machine the agents' loops come first."""
    allow_hosts: tuple[str, ...] = ()
    """More names the page may be reached by (server/ui/origin.py)."""
    scene_rate_hz: float = 20.0
    trace_rate_hz: float = 5.0
    pose_threshold_rad: float = 0.003
    slowed_scene_rate_hz: float = 2.0
    slowed_trace_rate_hz: float = 1.0
    shadows: bool = False


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        required=True,
        type=cli_types.rig_config,
        help="rig config file, or a shipped rig's name (e.g. xm430_pair)",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address to bind (default 127.0.0.1; anything else exposes a page without authentication)",
    )
    p.add_argument("--port", type=cli_types.port, default=8080, help="HTTP port, 1..65535 (default 8080)")
    p.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        type=cli_types.host_name,
        dest="allow_hosts",
        help="one more name the page may be opened by (besides localhost, 127.0.0.1, [::1], this "
        "machine's name and --host), e.g. a DNS name of this machine (repeatable)",
    )
    p.add_argument(
        "--place",
        action="append",
        default=[],
        metavar="ARM=X,Y,Z[,YAW_DEG]",
        help="where an arm's base stands in the 3D view, metres and degrees (repeatable)",
    )
    p.add_argument(
        "--nice",
        type=cli_types.int_range(0, 19),
        default=10,
        help="lower the UI's CPU priority by this much, 0..19 (default 10; the control loop comes first)",
    )
    rates = p.add_argument_group("page load (how often the page is sent updates; docs/performance.md)")
    rates.add_argument(
        "--scene-rate",
        type=cli_types.float_range(0.5, 120.0),
        default=20.0,
        metavar="HZ",
        help="3D poses sent at most this often (default 20; each keeps the page drawing 250 ms)",
    )
    rates.add_argument(
        "--trace-rate",
        type=cli_types.float_range(0.5, 60.0),
        default=5.0,
        metavar="HZ",
        help="trace chart updates per second (default 5)",
    )
    rates.add_argument(
        "--pose-threshold",
        type=cli_types.float_range(0.0, 0.5),
        default=0.003,
        metavar="RAD",
        help="send an arm's pose again only when a joint moved more than this (default 0.003; 0: any change)",
    )
    rates.add_argument(
        "--slowed-scene-rate",
        type=cli_types.float_range(0.5, 120.0),
        default=2.0,
        metavar="HZ",
        help="3D pose rate while the rig is slowed below 90 %% of its rate (default 2)",
    )
    rates.add_argument(
        "--slowed-trace-rate",
        type=cli_types.float_range(0.5, 60.0),
        default=1.0,
        metavar="HZ",
        help="trace rate while the rig is slowed (default 1)",
    )
    rates.add_argument(
        "--shadows",
        action="store_true",
        help="let the 3D view's lights cast shadows (off by default: each frame costs less)",
    )
    zenoh_options.add_arguments(p)


def parse_placements(items: list[str], arms) -> dict[str, Placement]:
    out = {}
    for item in items:
        arm, sep, spec = item.partition("=")
        if not sep:
            raise ConfigError(f"--place {item!r}: use ARM=X,Y,Z[,YAW_DEG], e.g. leader=0,0.3,0")
        if arm not in arms:
            raise ConfigError(f"--place {item!r}: no arm {arm!r}; arms: {', '.join(arms)}")
        try:
            out[arm] = Placement.parse(spec)
        except ValueError as exc:
            raise ConfigError(f"--place {item!r}: {exc}") from None
    return out


def run(args: argparse.Namespace) -> int:
    rig = load_rig(args.config)
    return main(
        UiConfig(
            config=args.config,
            host=args.host,
            port=args.port,
            placements=parse_placements(args.place, rig.arms),
            zenoh=zenoh_options.from_args(args),
            nice=args.nice,
            allow_hosts=tuple(args.allow_hosts),
            scene_rate_hz=args.scene_rate,
            trace_rate_hz=args.trace_rate,
            pose_threshold_rad=args.pose_threshold,
            slowed_scene_rate_hz=args.slowed_scene_rate,
            slowed_trace_rate_hz=args.slowed_trace_rate,
            shadows=args.shadows,
        )
    )


def host_warning(host: str) -> str | None:
    """The warning printed when the page is served beyond this machine (None on loopback)."""
    if host in LOOPBACK:
        return None
    return (
        f"WARNING: serving on {host}: the page has no authentication; anyone who can reach this "
        "address can switch modes, release the stop and turn torque off. Bind 127.0.0.1 (the default) "
        "and use an SSH tunnel for remote viewing."
    )


def check_bindable(host: str, port: int) -> None:
    """Refuse, with one line naming it, a port that is taken or an address that is not this machine's.

    viser itself would move to the next port on its own (and its thread dies on a port out of
    range, leaving the process hung), so the port is tried here first, the way asyncio binds it.
    """
    if not 0 <= port <= 65535:
        raise ConfigError(f"port {port} is out of range: give --port 1..65535")
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(
            f"--host {host!r} is not an address of this machine ({exc}): bind 127.0.0.1 (the "
            "default) or one of this machine's addresses"
        ) from None
    for family, kind, proto, _, address in infos:
        sock = socket.socket(family, kind, proto)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as asyncio's create_server
            if family == socket.AF_INET6:
                sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            sock.bind(address)
        except OSError as exc:
            if exc.errno == errno.EADDRNOTAVAIL and len(infos) > 1:
                continue  # that family is not enabled here; asyncio skips it too
            if exc.errno == errno.EADDRINUSE:
                raise ConfigError(
                    f"port {port} on {host} is taken (another `igbt ui` or `igbt demo`?): stop that "
                    "process or pick another port with --port"
                ) from None
            raise ConfigError(
                f"cannot serve on {host}:{port}: {exc.strerror or exc}; pick another --host or --port"
            ) from None
        finally:
            sock.close()


STOP_GRACE_S = 10.0
"""After SIGTERM / SIGINT the UI has this long to close cleanly, then it exits anyway."""
START_GRACE_S = 2.0
"""The same while it is still starting."""
ALARM_EXTRA_S = 3.0
"""The kernel's backstop (SIGALRM, default action) fires this long after the grace timer."""


class _StopSignals:
    """SIGINT / SIGTERM always end the UI.

    The first signal asks for a clean stop (``stop``); start-up checks it between its steps and
    waits for the Zenoh open in Python (``_open_or_stop``), so the handler runs at once. No
    KeyboardInterrupt is raised: one raised inside a native module's initialisation (nanobind's,
    under trimesh, while the UI imports) is a "Critical nanobind error" with a traceback.
    If the process is still there STOP_GRACE_S later (START_GRACE_S while starting), or at a
    second signal, it exits at once; if even that cannot run (a native call holding the GIL),
    SIGALRM ends it ALARM_EXTRA_S later.
    """

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self.serving = False
        self.count = 0

    def __call__(self, signum, _frame) -> None:
        self.count += 1
        self.stop.set()
        if self.count > 1:
            os._exit(128 + signum)
        # Still starting: nothing to close that matters (the UI has sent nothing), and a native call
        # (zenoh.open waiting for its router) may not give way to the KeyboardInterrupt: short grace.
        grace = STOP_GRACE_S if self.serving else START_GRACE_S
        timer = threading.Timer(grace, self._force, args=(signum, grace))
        timer.daemon = True
        timer.start()
        # The timer needs the GIL; a native call that holds it while it waits (a Zenoh close
        # waiting for a callback) would keep the process alive past its grace. SIGALRM with its
        # default action ends the process in the kernel, GIL or not, a little later.
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(math.ceil(grace + ALARM_EXTRA_S))

    @staticmethod
    def _force(signum: int, grace_s: float) -> None:
        logger.error("still not stopped %g s after the stop signal; exiting now", grace_s)
        os._exit(128 + signum)


def _open_or_stop(cfg, stop: threading.Event):
    """The Zenoh session, or None if ``stop`` is set first.

    zenoh.open blocks in native code until its router answers or its timeout (about 10 s against
    a listener that never speaks Zenoh), and Python runs a signal handler only between bytecodes
    of the main thread. So the open runs in a thread and the main thread waits here, in Python.
    A session that opens after the wait gave up is closed by that thread.
    """
    done = threading.Event()
    lock = threading.Lock()
    result: dict = {}

    def opening() -> None:
        try:
            session = open_session(cfg)
        except Exception as exc:  # noqa: BLE001 - re-raised in the main thread
            result["error"] = exc
            done.set()
            return
        with lock:
            if result.get("abandoned"):
                session.close()
            else:
                result["session"] = session
                done.set()

    threading.Thread(target=opening, name="zenoh-open", daemon=True).start()
    while not done.wait(0.05):
        if stop.is_set():
            with lock:
                if not done.is_set():
                    result["abandoned"] = True
                    return None
    if "error" in result:
        raise result["error"]
    return result["session"]  # if stop is set by now, main's clean-up closes it


def main(config: UiConfig, stop: threading.Event | None = None) -> int:
    check_bindable(config.host, config.port)
    if config.nice > 0:
        try:
            os.nice(config.nice)  # before the heavy imports and the URDF loading
        except OSError as exc:
            raise ConfigError(f"--nice {config.nice}: {exc.strerror}; give --nice 0..19") from None
    stop = stop or threading.Event()
    signals = _StopSignals(stop)
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, signals)
    session = app = clock = None
    try:
        from server.ui.app import UiApp, UiOptions

        rig = load_rig(config.config)
        warning = host_warning(config.host)
        if warning:
            logger.warning("%s", warning)
        if stop.is_set():
            return 0
        session = _open_or_stop(zenoh_options.session_config(rig.zenoh, config.zenoh), stop)
        if session is None or stop.is_set():
            return 0
        clock = clock_sync.start_client(session, rig.name)  # rig time from the coordinator's clock
        try:
            app = UiApp(
                rig,
                session,
                UiOptions(
                    host=config.host,
                    port=config.port,
                    placements=config.placements,
                    allow_hosts=config.allow_hosts,
                    scene_rate_hz=config.scene_rate_hz,
                    trace_rate_hz=config.trace_rate_hz,
                    pose_threshold_rad=config.pose_threshold_rad,
                    slowed_scene_rate_hz=config.slowed_scene_rate_hz,
                    slowed_trace_rate_hz=config.slowed_trace_rate_hz,
                    shadows=config.shadows,
                ),
            )
        except OSError as exc:
            raise ConfigError(
                f"could not serve on {config.host}:{config.port}: {exc}; is another "
                "`igbt ui` running? pick another port with --port"
            ) from None
        if config.port and app.server.get_port() != config.port:
            raise ConfigError(
                f"port {config.port} on {config.host} was taken while the UI started (viser moved "
                f"to {app.server.get_port()}): stop the other process or pick another port with --port"
            )
        if stop.is_set():
            return 0
        signals.serving = True
        # The ready line (igbt demo and the tests wait for it): on stdout.
        print(f"[ui] serving {app.url} (rig {rig.name!r})", flush=True)
        stop.wait()
        return 0
    finally:
        signals.serving = True  # a signal during the clean-up only sets stop (and the grace timer)
        if app is not None:
            app.close()
        if clock is not None:
            clock.close()
        if session is not None:
            session.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        logger.info("stopped")
