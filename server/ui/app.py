"""The page: layout, theme and the loops that keep it live.

Layout: the 3D view fills the page. The control panel (docked right) starts
with the always-visible STOP and Release buttons, then the mode and the
settings, then the virtual operator of emulated leaders. A second panel
(docked left) holds the live traces and the status.

Three threads drive the page, none of them on the control path:
the scene at ``scene_rate_hz`` (20 Hz: poses, the contact arrow and gate discs, drag handle), the status and the
banner at ``panel_rate_hz`` (10 Hz) and the traces at ``trace_rate_hz`` (5 Hz), and
a 1 Hz sync that asks the coordinator for its settings (a Zenoh query) so the
widgets show what is in force.

Light on the rig (docs/performance.md, "UI impact on the rig"): viser's page renders the 3D
view on demand (each scene update keeps it drawing for 250 ms, then a 1 Hz heartbeat), so the
UI process decides how often the page draws. It sends an arm's pose only when a joint moved
more than ``pose_threshold_rad``, one batch per tick (``server.atomic()``), asks for no shadows
(``shadows``: a cheaper frame), and while the rig is slowed (server/ui/health.py) sends at
``slowed_scene_rate_hz`` and ``slowed_trace_rate_hz`` only.
"""

from __future__ import annotations

import base64
import logging
import threading
import time

import msgspec
import viser
import zenoh

from agents import messages as wire
from agents import resources
from agents.config import RigConfig
from server.ui.contact_view import ContactView
from server.ui.controls import ControlPublisher, Controls
from server.ui.health import RigHealth
from server.ui.inputs import PageInputs
from server.ui.link_panel import LinkPanel
from server.ui.operator import LeaderOperator
from server.ui.origin import OriginGuard, guarded, require_hooked
from server.ui.page_title import PageTitle
from server.ui.placement import Placement
from server.ui.recording import RecordingPanel, title_suffix
from server.ui.scene import LEADER_RGB, RigScene
from server.ui.status import StatusPanel
from server.ui.telemetry import Telemetry
from server.ui.traces import TracePanel

logger = logging.getLogger(__name__)

BRAND_RGB: tuple[int, int, int] = (int(LEADER_RGB[0] * 255), int(LEADER_RGB[1] * 255), int(LEADER_RGB[2] * 255))


class UiOptions(msgspec.Struct, frozen=True, kw_only=True):
    host: str = "127.0.0.1"
    port: int = 8080
    scene_rate_hz: float = 20.0
    """How often the 3D poses are sent at most (each send keeps the page drawing for 250 ms)."""
    panel_rate_hz: float = 10.0
    """The status panel, the rig-slowed banner, the link and recording panels."""
    trace_rate_hz: float = 5.0
    """How often the trace chart gets the newest window (the whole 10 s each time)."""
    pose_threshold_rad: float = 0.003
    """A pose is sent again only when a joint moved more than this (0: any change of 0.1 mrad)."""
    slowed_scene_rate_hz: float = 2.0
    """The pose rate while the rig is slowed (the banner is up): the page's renderer then idles."""
    slowed_trace_rate_hz: float = 1.0
    """The trace rate while the rig is slowed."""
    shadows: bool = False
    """Whether viser's default lights cast shadows: off, a frame costs less (software WebGL above all)."""
    sync_period_s: float = 1.0
    placements: dict[str, Placement] = msgspec.field(default_factory=dict)
    """Per arm: where its base stands (UI only; default: a row, see server.ui.scene)."""
    allow_hosts: tuple[str, ...] = ()
    """More names the page may be reached by (``igbt ui --allow-host``; server/ui/origin.py)."""


def logo_data_uri() -> str | None:
    path = resources.web_assets_dir() / "logo.svg"
    if not path.is_file():
        return None
    return "data:image/svg+xml;base64," + base64.b64encode(path.read_bytes()).decode()


_GUARDS: dict[int, OriginGuard] = {}


_TITLES: dict[int, PageTitle] = {}


def origin_guard(server: viser.ViserServer) -> OriginGuard:
    """The Origin/Host check in front of a server made by :func:`themed_server`."""
    return _GUARDS[id(server)]


def page_title(server: viser.ViserServer) -> PageTitle:
    """The browser tab's title of a server made by :func:`themed_server` (its label at first)."""
    return _TITLES[id(server)]


def themed_server(host: str, port: int, label: str, allow_hosts: tuple[str, ...] = ()) -> viser.ViserServer:
    """A viser server with the project's theme (logo, colours, panel width): the live UI and replay.

    It serves only same-origin websockets and known Host headers (server/ui/origin.py);
    ``allow_hosts``: more names the page may be reached by (``--allow-host``).
    """
    with guarded(OriginGuard(host, allow_hosts)) as guard:
        server = viser.ViserServer(host=host, port=port, verbose=False, label=label)
    require_hooked(guard, server.stop)
    _GUARDS[id(server)] = guard
    logo = logo_data_uri()
    server.gui.configure_theme(
        titlebar_content={
            "buttons": None,
            "image": {"image_url_light": logo, "image_url_dark": None, "image_alt": "igbt-teleop", "href": None},
        }
        if logo
        else None,
        control_width="medium",
        dark_mode=False,
        show_logo=False,
        show_share_button=False,
        brand_color=BRAND_RGB,
    )
    _TITLES[id(server)] = PageTitle(server, label)
    return server


def title_text(rig: RigConfig, mode: str) -> str:
    return f"igbt · {rig.name} · {mode.upper()}"


class UiApp:
    """The whole page for one rig on an open Zenoh session; :meth:`close` stops it."""

    def __init__(self, rig: RigConfig, session: zenoh.Session, options: UiOptions | None = None) -> None:
        self.rig, self.session = rig, session
        self.options = opts = options or UiOptions()
        self.telemetry = Telemetry(rig, session)
        self.server = server = themed_server(
            opts.host, opts.port, title_text(rig, rig.coordinator.mode), allow_hosts=opts.allow_hosts
        )
        self.mode_shown = rig.coordinator.mode
        self.label_shown = title_text(rig, rig.coordinator.mode)
        self.publisher = ControlPublisher(rig, session)
        self.scene = RigScene(server, rig, opts.placements, pose_threshold_rad=opts.pose_threshold_rad)
        self.contact = ContactView(server, rig, self.scene)
        """The follower's tip-force arrow and the leader's gate discs (server/ui/contact_view.py)."""
        server.scene.configure_default_lights(True, cast_shadow=opts.shadows)
        gui = server.gui
        server.gui.main_panel.dock_right()
        self.header = gui.add_markdown(self._header(rig.coordinator.mode, False))
        self.stop_button = gui.add_button(
            "STOP", color="red", icon=viser.Icon.HAND_STOP, hint="every arm into its safe hold"
        )
        self.release_button = gui.add_button("Release stop", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.health = RigHealth(server, rig, self.telemetry)
        """The "rig is slowed" banner (server/ui/health.py)."""
        self.inputs = inputs = PageInputs()
        """The page's refused messages (server/ui/inputs.py)."""
        inputs.install(server)
        self.origin = origin_guard(server)
        """The Origin/Host check (server/ui/origin.py): what it refused."""
        self.controls = Controls(server, rig, self.publisher, self.telemetry, inputs)
        self.stop_button.on_click(inputs.button(self.stop_button, lambda _: self.controls.stop()))
        self.release_button.on_click(inputs.button(self.release_button, lambda _: self.controls.release()))
        self.operators = [
            LeaderOperator(
                server,
                rig,
                p.leader,
                session,
                self.telemetry,
                self.scene.arms[p.leader].root if p.leader in self.scene.arms else None,
                inputs,
            )
            for p in rig.pairs
        ]
        self.recording = RecordingPanel(server, rig, session, inputs)
        self.side = gui.add_panel()
        with self.side.add_tab("Live", icon=viser.Icon.CHART_LINE):
            self.traces = TracePanel(server, rig, self.telemetry)
            self.status = StatusPanel(server, rig, self.telemetry)
        with self.side.add_tab("Link", icon=viser.Icon.ROUTER):
            self.link = LinkPanel(server, rig, self.telemetry)
        self.side.dock_left()
        self.side.set_width(460)
        self._token = session.liveliness().declare_token(wire.key(rig.name, "alive", "ui"))
        self._stop = threading.Event()
        self.rates = {"scene": 0, "panels": 0, "sync": 0}
        self._last_sent = {"scene": -1e9, "traces": -1e9}
        """Loop iterations so far, per thread (for tests and the benchmark)."""
        self._threads = [
            threading.Thread(target=self._loop, args=(name, period, fn), name=f"ui-{name}", daemon=True)
            for name, period, fn in (
                ("scene", 1.0 / opts.scene_rate_hz, self._scene_tick),
                ("panels", 1.0 / opts.panel_rate_hz, self._panel_tick),
                ("sync", opts.sync_period_s, self._sync_tick),
            )
        ]
        for t in self._threads:
            t.start()

    @property
    def url(self) -> str:
        return f"http://{self.options.host}:{self.server.get_port()}"

    def _header(self, mode: str, stopped: bool) -> str:
        stop = "  **· STOPPED**" if stopped else ""
        return f"### {self.rig.name} · {mode.upper()}{stop}\n{self.rig.description}"

    # -- loops ---------------------------------------------------------------------------
    def _loop(self, name: str, period_s: float, fn) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            try:
                fn()
            except Exception as exc:  # noqa: BLE001 - a UI glitch must not end the page
                logger.error("%s loop: %s: %s", name, type(exc).__name__, exc)
            self.rates[name] += 1
            next_t = max(next_t + period_s, time.monotonic() - period_s)
            self._stop.wait(max(next_t - time.monotonic(), 0.0))

    def _due(self, what: str, rate_hz: float) -> bool:
        """Whether ``what`` may be sent again at ``rate_hz`` (and if so, count it as sent now)."""
        now = time.monotonic()
        if rate_hz <= 0.0 or now - self._last_sent[what] < 0.999 / rate_hz:
            return False
        self._last_sent[what] = now
        return True

    def _scene_tick(self) -> None:
        opts = self.options
        if self._due("scene", opts.slowed_scene_rate_hz if self.health.slowed else opts.scene_rate_hz):
            with self.telemetry.lock:
                states = dict(self.telemetry.store.states)
                worlds = dict(self.telemetry.store.worlds)
                status = self.telemetry.store.status
            self.scene.update(states)
            self.contact.update(states, status, worlds)
        for op in self.operators:
            op.update()

    def _panel_tick(self) -> None:
        opts = self.options
        self.health.update()
        if self._due("traces", opts.slowed_trace_rate_hz if self.health.slowed else opts.trace_rate_hz):
            self.traces.update()
        self.status.update()
        self.link.update()
        self.recording.update()
        st = self.telemetry.status()
        self._show_mode(st.mode if st is not None else self.mode_shown, st.stopped if st is not None else False)

    def _sync_tick(self) -> None:
        self.controls.sync(self.publisher.settings(timeout_s=0.5))

    def _show_mode(self, mode: wire.ModeName, stopped: bool) -> None:
        text = self._header(mode, stopped)
        if text != self.header.content:
            self.header.content = text
        label = title_text(self.rig, mode) + title_suffix(self.recording.status())
        if label != self.label_shown:
            self.mode_shown, self.label_shown = mode, label
            self.server.gui.set_panel_label(label)
            page_title(self.server).text = label  # the tab: rig, mode and ● REC while recording

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=3.0)
        for op in self.operators:
            op.close()
        try:
            self._token.undeclare()
        except zenoh.ZError:
            pass
        self.publisher.close()
        self.recording.close()
        self.telemetry.close()
        self.inputs.uninstall()
        self.server.stop()
        _GUARDS.pop(id(self.server), None)
        _TITLES.pop(id(self.server), None)
