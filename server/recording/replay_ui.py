"""The replay page (viser): one recorded episode in the browser.

Both arms in 3D (the live UI's :class:`server.ui.scene.RigScene`, posed from the recorded
follower and leader positions; the follower's ghost at the recorded ``action``), the current and
gate traces of one joint around the current time with a cursor at it, the camera frames nearest
the time, a time slider, play / pause, speed and the episode's info.

The Play button turns into Pause while playing (and back at the end). A time set on the slider
while playing, dragged or typed into its box, is a seek: the player goes on from there, and the
page leaves the slider alone for :data:`USER_HOLD_S` after the user's last change, so the digits
being typed are not overwritten by the player's time.

One thread renders at ``render_rate_hz`` (poses, camera, slider) and pushes the traces at
``trace_rate_hz``; nothing is sent when the time has not moved. With ``--drive`` the page
follows the drive's clock (server/recording/replay_drive.py) and its time controls are disabled
until the drive ends: the follower's path is not scrubbed.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import msgspec
import numpy as np
import viser
import viser.uplot as vu

from server.recording.replay_model import CameraFrames, EpisodeModel
from server.ui.app import themed_server
from server.ui.scene import RigScene
from server.ui.traces import data_series

logger = logging.getLogger(__name__)

SPEEDS = {"0.1x": 0.1, "0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0}
CURSOR_RGB = "#222222"
USER_HOLD_S = 1.0
"""After the user's last change of the time slider, the player does not write it for this long."""


class ReplayOptions(msgspec.Struct, frozen=True, kw_only=True):
    host: str = "127.0.0.1"
    port: int = 8081
    speed: float = 1.0
    render_rate_hz: float = 30.0
    trace_rate_hz: float = 10.0
    half_window_s: float = 5.0
    """The traces show this long before and after the current time."""
    autoplay: bool = False


class Timeline:
    """The replay clock: a time in [0, duration], playing or paused, at a speed (thread-safe)."""

    def __init__(self, duration_s: float, speed: float = 1.0, hold_s: float = USER_HOLD_S) -> None:
        self.duration_s = duration_s
        self.speed = speed
        self.playing = False
        self.hold_s = hold_s
        self._t = 0.0
        self._user_at: float | None = None
        self._lock = threading.Lock()

    @property
    def t_s(self) -> float:
        with self._lock:
            return self._t

    def seek(self, t_s: float) -> None:
        with self._lock:
            self._t = float(np.clip(t_s, 0.0, self.duration_s))

    def toggle(self) -> bool:
        """Play / pause; play at the end starts again from 0. Whether it plays now."""
        with self._lock:
            if not self.playing and self._t >= self.duration_s:
                self._t = 0.0
            self.playing = not self.playing
            return self.playing

    def user_seek(self, t_s: float, now_s: float) -> None:
        """The user set the time (slider or its box) at ``now_s`` (``time.monotonic``): a seek that
        keeps playing if it played; :meth:`slider_free` is false for ``hold_s`` after it."""
        self.seek(t_s)
        with self._lock:
            self._user_at = now_s

    def slider_free(self, now_s: float) -> bool:
        """May the player write the time slider at ``now_s`` (the user has not just set it)?"""
        with self._lock:
            return self._user_at is None or now_s - self._user_at >= self.hold_s

    def advance(self, dt_s: float) -> float:
        """Move on by ``dt_s`` of wall time when playing; stops at the end. The new time."""
        with self._lock:
            if self.playing:
                self._t = min(self._t + dt_s * self.speed, self.duration_s)
                if self._t >= self.duration_s:
                    self.playing = False
            return self._t


def _trace_chart(gui, model: EpisodeModel, pair: str, joint: int, half: float) -> viser.GuiUplotHandle:
    series = (
        vu.Series(label="t - now (s)"),
        *data_series(),
        vu.Series(label="now", stroke=CURSOR_RGB, width=1.5, scale="cursor", show=True),
    )

    def soft(h: float) -> dict:
        return {"min": {"soft": -h, "mode": 1, "pad": 0.1}, "max": {"soft": h, "mode": 1, "pad": 0.1}}

    return gui.add_uplot(
        data=model.trace_window(pair, joint, 0.0, half),
        series=series,
        bands=(vu.Band(series=(1, 2), fill="rgba(46, 158, 91, 0.15)"),),
        scales={
            "x": vu.Scale(time=False, auto=False, range=(-half, half)),
            "A": {"auto": True, "range": soft(0.1)},
            "rad": {"auto": True, "range": soft(0.1)},
            "cursor": {"auto": False, "range": (0.0, 1.0)},
        },
        axes=(
            vu.Axis(label="time from now (s)", side=2),
            vu.Axis(label="current (A)", scale="A", side=3),
            vu.Axis(label="position (rad)", scale="rad", side=1, grid={"show": False}),
            vu.Axis(scale="cursor", show=False),
        ),
        title="Currents and gate (A), positions (rad)",
        aspect=1.3,
    )


class ReplayApp:
    """The replay page of one episode; :meth:`close` stops it."""

    def __init__(
        self,
        model: EpisodeModel,
        cameras: list[CameraFrames],
        options: ReplayOptions | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.model, self.cameras = model, cameras
        self.options = opts = options or ReplayOptions()
        self.timeline = Timeline(model.duration_s, opts.speed)
        self.timeline.playing = opts.autoplay
        self.clock = clock
        rig = model.rig
        self.server = server = themed_server(
            opts.host, opts.port, f"igbt replay · {rig.name} · episode {model.episode}"
        )
        self.scene = RigScene(server, rig)
        gui = server.gui
        gui.main_panel.dock_right()
        self.info = gui.add_markdown(f"### Replay · {rig.name}\n{model.info.markdown()}")
        self.slider = gui.add_slider(
            "Time (s)",
            min=0.0,
            max=max(model.duration_s, 1.0 / model.fps),
            step=1.0 / model.fps,
            initial_value=0.0,
            hint="drag to any instant of the episode",
        )
        self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, hint="play / pause")
        self._play_shown = False
        self._slider_written: float | None = None
        """The last time the player wrote on the slider: another value there is the user's."""
        labels = tuple(SPEEDS)
        initial = next((k for k, v in SPEEDS.items() if v == opts.speed), None)
        if initial is None:
            labels = (f"{opts.speed:g}x", *labels)
            initial = labels[0]
        self._speeds = {**SPEEDS, labels[0]: opts.speed}
        self.speed = gui.add_dropdown("Speed", labels, initial_value=initial)
        self.status = gui.add_markdown(self._status_text())
        self.slider.on_update(self._on_slider)
        self.play.on_click(lambda _: self.toggle())
        self.speed.on_update(lambda _: setattr(self.timeline, "speed", self._speeds[self.speed.value]))
        self.side = gui.add_panel()
        with self.side.add_tab("Episode", icon=viser.Icon.CHART_LINE):
            self.choices = model.joint_choices()
            jl = tuple(self.choices)
            self.joint = gui.add_dropdown("Joint", jl, initial_value=jl[0], hint="which joint the traces show")
            self.chart = _trace_chart(gui, model, *self.choices[jl[0]], opts.half_window_s)
            self.images: dict[str, viser.GuiImageHandle] = {}
            for cam in cameras:
                self.images[cam.name] = gui.add_image(
                    np.zeros((24, 32, 3), dtype=np.uint8), label=f"camera: {cam.name}", format="jpeg"
                )
        self.side.dock_left()
        self.side.set_width(460)
        if clock is not None:
            self.slider.disabled = True
            self.play.disabled = True
            self.speed.disabled = True
        self.timings_s: dict[str, list[float]] = {"render": [], "traces": []}
        """Wall time of each render and trace push that sent something (for the benchmark)."""
        self.renders = 0
        self._shown: dict[str, object] = {}
        self._stop = threading.Event()
        self._render(force=True)
        self._thread = threading.Thread(target=self._loop, name="replay-ui", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"http://{self.options.host}:{self.server.get_port()}"

    # -- controls ------------------------------------------------------------------------------
    async def _on_slider(self, event) -> None:
        # A coroutine: viser runs it on its event loop right after storing the client's value, so
        # the render thread has (almost) no chance to write the player's time over it first; and
        # :meth:`_user_moved_slider` catches the value if it does run first.
        if event.client is None or self.clock is not None:  # our own update of the slider, or driving
            return
        value = float(self.slider.value)
        self._slider_written = value  # seen: :meth:`_user_moved_slider` need not seek again
        self.timeline.user_seek(value, time.monotonic())

    def toggle(self) -> None:
        self.timeline.toggle()
        self._show_play()

    def seek(self, t_s: float) -> None:
        self.timeline.seek(t_s)

    def _show_play(self) -> None:
        """The button says what a click does: Pause while playing, Play otherwise."""
        playing = self.timeline.playing
        if playing != self._play_shown:
            self._play_shown = playing
            self.play.label = "Pause" if playing else "Play"
            self.play.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    def _user_moved_slider(self, now_s: float) -> None:
        """A slider value the player did not write is the user's: seek there (its callback may not
        have run yet), so the next write of the player's time does not undo it."""
        if self.clock is not None or self._slider_written is None:
            return
        value = float(self.slider.value)
        if abs(value - self._slider_written) > 1e-9:
            self._slider_written = value
            self.timeline.user_seek(value, now_s)

    def release_clock(self) -> None:
        """The drive is over: the time controls are the user's again (from where the drive ended)."""
        if self.clock is not None:
            self.timeline.seek(self.clock())
        self.clock = None
        self.slider.disabled = self.play.disabled = self.speed.disabled = False

    def _status_text(self) -> str:
        t = self.clock() if self.clock is not None else self.timeline.t_s
        i = self.model.index_at(t)
        who = "driving the follower" if self.clock is not None else ("playing" if self.timeline.playing else "paused")
        text = f"**{t:.2f} s** / {self.model.duration_s:.2f} s · frame {i} · {self.model.mode_at(t).upper()} · {who}"
        for cam in self.cameras:
            if cam.error:
                text += f"  \ncamera {cam.name}: {cam.error}"
            elif not cam.done.is_set():
                text += f"  \ncamera {cam.name}: decoding ({len(cam)} frames so far)"
        return text

    # -- rendering -------------------------------------------------------------------------
    def _loop(self) -> None:
        period = 1.0 / self.options.render_rate_hz
        trace_every = max(1, round(self.options.render_rate_hz / self.options.trace_rate_hz))
        last = time.monotonic()
        k = 0
        while not self._stop.wait(period):
            now = time.monotonic()
            self.timeline.advance(now - last)
            last = now
            try:
                self._render(traces=k % trace_every == 0)
            except Exception as exc:  # noqa: BLE001 - a glitch must not end the page
                logger.error("render: %s: %s", type(exc).__name__, exc)
            k += 1

    def _time(self) -> float:
        if self.clock is not None:
            t = float(np.clip(self.clock(), 0.0, self.model.duration_s))
            self.timeline.seek(t)
            return t
        return self.timeline.t_s

    def _render(self, force: bool = False, traces: bool = True) -> None:
        now = time.monotonic()
        self._user_moved_slider(now)
        t = self._time()
        i = self.model.index_at(t)
        t0 = time.perf_counter()
        sent = False
        if force or self._shown.get("frame") != i:
            poses = self.model.poses_at(t)
            with self.server.atomic():
                for name, view in self.scene.arms.items():
                    p = poses.get(name)
                    if p is not None:
                        view.pose(p.q_rad, p.goal_position_rad)
            self._shown["frame"] = i
            sent = True
        for cam in self.cameras:
            got = cam.jpeg_at(t)
            if got is not None and (force or self._shown.get(cam.name) != got[0]):
                image = cam.frame_at(t)
                if image is not None:
                    self.images[cam.name].image = image
                    self._shown[cam.name] = got[0]
                    sent = True
        slider_t = round(i / self.model.fps, 6)
        if abs(float(self.slider.value) - slider_t) > 0.5 / self.model.fps and (
            self.clock is not None or self.timeline.slider_free(now)
        ):
            self.slider.value = slider_t  # type: ignore[misc]  # viser: the value setter is not next to its getter
            self._slider_written = slider_t
        elif self._slider_written is None:
            self._slider_written = float(self.slider.value)
        self._show_play()
        text = self._status_text()
        if text != self.status.content:
            self.status.content = text
        if sent:
            self.timings_s["render"].append(time.perf_counter() - t0)
            self.renders += 1
        if traces or force:
            key = (i, self.joint.value)
            if force or self._shown.get("traces") != key:
                t1 = time.perf_counter()
                pair, joint = self.choices[self.joint.value]
                self.chart.data = self.model.trace_window(pair, joint, i / self.model.fps, self.options.half_window_s)
                self._shown["traces"] = key
                self.timings_s["traces"].append(time.perf_counter() - t1)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=3.0)
        self.server.stop()
