"""The recording panel: a banner with the recorder's state and its Record / Next / Stop / Discard /
Mark-failed buttons.

The recorder is its own process (`igbt record`, or started by `igbt demo --record PATH`); the
panel only listens to ``igbt/<rig>/recorder/status`` and puts ``RecorderControl`` on
``igbt/<rig>/recorder/control``. Without a recorder (no status for 2 s) the buttons are
disabled and the banner says how to start one.
"""

from __future__ import annotations

import threading
import time

import viser
import zenoh

from agents import delivery, rig_clock
from agents import messages as wire
from agents.config import RigConfig
from server.ui.inputs import PageInputs

SILENT_AFTER_S = 2.0
PHASE_ICON = {"recording": "🔴", "resetting": "⏸", "saving": "💾", "idle": "⏹", "done": "✅", "error": "⚠️"}


def banner_text(st: wire.RecorderStatus | None, rig: RigConfig) -> str:
    """Markdown of the banner for a status (None: no recorder heard)."""
    if st is None:
        return (
            f"**No recorder.** Start one beside the rig: `igbt record --config {rig.path or 'RIG.toml'} "
            "--dataset PATH --task TEXT --start-idle`"
        )
    target = f" of {st.episodes_target}" if st.episodes_target else ""
    line = (
        f"{PHASE_ICON.get(st.phase, '')} **{st.phase.upper()}** · episode {st.episode_index} "
        f"· saved {st.episodes_saved}{target} · {st.elapsed_s:.1f}"
        + (f" / {st.phase_time_s:.0f}" if st.phase_time_s else "")
        + " s"
    )
    if st.phase == "recording":
        line += f" · {st.frames} frames" + ("" if st.success else " · **marked failed**")
    out = line
    if st.phase in ("recording", "saving"):
        out += "\n\n" + quality_line(st)
        if st.quality:
            out += f"\n\n⚠️ **will be saved as not success:** {st.quality}"
    out += f"\n\n`{st.dataset}` · {st.task}"
    if st.message:
        # An episode the recorder judged by its frames (stale, faulted) stands out from other events.
        out += f"\n\n⚠️ **{st.message}**" if "NOT success" in st.message else f"\n\n{st.message}"
    return out


def quality_line(st: wire.RecorderStatus) -> str:
    """The live counts of the episode in progress: stale (with its share and the limit), late, faulted."""
    share = st.stale_frames / st.frames if st.frames else 0.0
    return (
        f"stale {st.stale_frames} ({share:.0%} of {st.max_stale_fraction:.0%} allowed) "
        f"· late {st.late_frames} · faulted {st.fault_frames}"
    )


def title_suffix(st: wire.RecorderStatus | None) -> str:
    """What the page title adds while recording (visible on every tab)."""
    if st is None or st.phase != "recording":
        return ""
    return f" · ● REC {st.episode_index} {st.elapsed_s:.0f}s"


class RecordingPanel:
    """Widgets in the current GUI container; :meth:`update` from the UI's panel loop."""

    def __init__(
        self, server: viser.ViserServer, rig: RigConfig, session: zenoh.Session, inputs: PageInputs | None = None
    ) -> None:
        self.rig, self.session = rig, session
        self.inputs = inputs = inputs or PageInputs()
        self._lock = threading.Lock()
        self.latest: wire.RecorderStatus | None = None
        self._rx_s = 0.0
        self._seq = 0
        self.sent: list[str] = []
        """Actions put so far (tests)."""
        dec = wire.WireDecoder(wire.RecorderStatus)
        self._dec = dec
        self._sub = session.declare_subscriber(wire.key(rig.name, "recorder", "status"), self._on_status)
        self._pub = delivery.request_publisher(session, wire.key(rig.name, "recorder", "control"))
        gui = server.gui
        with gui.add_folder("Recording", expand_by_default=True):
            self.banner = gui.add_markdown(banner_text(None, rig))
            self.record = gui.add_button(
                "Record",
                color="red",
                icon=viser.Icon.PLAYER_RECORD,
                hint="start an episode now (also ends a reset early)",
            )
            self.next = gui.add_button(
                "Save & next", icon=viser.Icon.PLAYER_TRACK_NEXT, hint="save the episode and go on to the reset period"
            )
            self.stop = gui.add_button("Stop", icon=viser.Icon.PLAYER_STOP, hint="save the episode and stay idle")
            self.discard = gui.add_button("Discard", icon=viser.Icon.TRASH, hint="drop the episode (record it again)")
            self.failed = gui.add_button(
                "Mark failed",
                color="orange",
                icon=viser.Icon.X,
                hint="save the episode in progress with success = false",
            )
            self.notes = gui.add_text("Notes", initial_value="", hint="operator notes for the episode in progress")
        buttons: tuple[tuple[viser.GuiButtonHandle, wire.RecorderAction], ...] = (
            (self.record, "record"),
            (self.next, "next"),
            (self.stop, "stop"),
            (self.discard, "discard"),
            (self.failed, "mark_failed"),
        )
        for button, action in buttons:
            button.on_click(inputs.button(button, lambda _, a=action: self.act(a)))
        self.notes.on_update(inputs.text(self.notes, lambda _: None))
        self._shown = ""
        self.update()

    def _on_status(self, sample: zenoh.Sample) -> None:
        msg = self._dec.try_decode(sample.payload.to_bytes())
        if msg is not None:
            with self._lock:
                self.latest, self._rx_s = msg, time.monotonic()

    def status(self) -> wire.RecorderStatus | None:
        """The newest status, or None when the recorder has been silent for SILENT_AFTER_S."""
        with self._lock:
            if self.latest is None or time.monotonic() - self._rx_s > SILENT_AFTER_S:
                return None
            return self.latest

    def act(self, action: wire.RecorderAction) -> None:
        self._seq += 1
        self._pub.put(
            wire.encode(
                wire.RecorderControl(seq=self._seq, stamp_ns=rig_clock.now_ns(), action=action, notes=self.notes.value)
            )
        )
        self.sent.append(action)

    def update(self) -> None:
        st = self.status()
        text = banner_text(st, self.rig)
        if text != self._shown:
            self.banner.content = self._shown = text
        phase = st.phase if st is not None else None
        # Only on a change: viser sends every assignment, and five button updates at 10 Hz kept a
        # starved page re-rendering the buttons under Playwright's clicks (issue 18 part 1).
        for button, off in (
            (self.record, phase not in ("idle", "resetting")),
            (self.next, phase not in ("recording", "resetting")),
            (self.stop, phase not in ("recording", "resetting")),
            (self.discard, phase != "recording"),
            (self.failed, phase != "recording"),
        ):
            if button.disabled != off:
                button.disabled = off

    def close(self) -> None:
        for entity in (self._sub, self._pub):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass
