"""The recording session: episodes of a running rig into a LeRobot dataset.

A :class:`Recorder` listens to the rig like the UI does (:class:`server.ui.telemetry.Telemetry`),
samples frames on the dataset's grid (:mod:`server.recording.sampler`) and writes them on a
writer thread (:class:`server.recording.dataset.DatasetWriter`), so neither a slow disk nor a
video encoder ever delays the sampling, and nothing the recorder does touches the control loop
(it is one more Zenoh subscriber).

Phases (``RecorderStatus.phase``): ``idle`` -> ``recording`` (until ``episode_time_s`` or an
action) -> ``saving`` -> ``resetting`` (``reset_time_s``, not recorded) -> ``recording`` ...
-> ``done`` when the target episode count is reached or on ``quit``. Actions come from the
keyboard (:mod:`server.recording.keys`) or ``igbt/<rig>/recorder/control`` (the UI's buttons):

- ``record``: start an episode now (from idle, or to cut a reset short);
- ``next``: save the episode in progress and go on; ``stop``: save it and stay idle;
- ``discard``: drop the episode in progress and record it again after the reset;
- ``mark_failed``: the episode in progress is saved with ``success = false``;
- ``quit``: save the episode in progress and end the session.

Each episode's stale, late and faulted frames are counted live (``RecorderStatus``); an episode
with more than ``max_stale_fraction`` of stale frames, or with a fault in it, is saved with
``success = false`` and the save message says why (server/recording/quality.py).

A write error (disk full, the folder gone) stops the session in phase ``error``: the episodes
saved before stay intact, the one in progress is dropped, and the message says why.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec
import zenoh

from agents import delivery, rig_clock
from agents import messages as wire
from agents.config import RigConfig
from server.recording.cameras import Camera
from server.recording.dataset import DatasetWriter
from server.recording.features import Layout
from server.recording.quality import DEFAULT_MAX_STALE_FRACTION, EpisodeQuality
from server.recording.sampler import EpisodeClock, FrameSampler
from server.ui.telemetry import Telemetry

STATUS_PERIOD_S = 0.2


class SessionPlan(msgspec.Struct, frozen=True, kw_only=True):
    task: str
    episodes: int = 0
    """Episodes to record in this session; 0: until quit."""
    episode_time_s: float = 30.0
    """0: no limit (an action ends the episode)."""
    reset_time_s: float = 10.0
    start_idle: bool = False
    """Wait for ``record`` before the first episode (the UI's Record button)."""
    notes: str = ""
    max_stale_fraction: float = DEFAULT_MAX_STALE_FRACTION
    """Above this share of stale frames an episode is saved as not success."""


class Recorder:
    """One recording session over an open Zenoh session; :meth:`run` blocks until it ends."""

    def __init__(
        self,
        rig: RigConfig,
        session: zenoh.Session,
        writer: DatasetWriter,
        layout: Layout,
        cameras: dict[str, Camera],
        plan: SessionPlan,
        *,
        fps: int,
        on_status: Callable[[wire.RecorderStatus], None] | None = None,
    ) -> None:
        self.rig, self.session, self.writer, self.layout = rig, session, writer, layout
        self.cameras, self.plan, self.fps = cameras, plan, fps
        self.on_status = on_status
        self.telemetry = Telemetry(rig, session, window_s=1.0, trace_rate_hz=5.0)
        self.sampler = FrameSampler(
            self.telemetry, layout, cameras, fps, self._sink, stale_s=rig.coordinator.stale_ms / 1000.0
        )
        self.actions: queue.Queue[str] = queue.Queue()
        self._writes: queue.Queue[tuple] = queue.Queue()
        self._results: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._episode_token = 0
        self._current = -1
        self.phase: wire.RecorderPhase = "idle"
        self.phase_t0 = time.monotonic()
        self.saved: list[int] = []
        self.success = True
        self.notes = plan.notes
        self.message = ""
        self.error = ""
        self.frames = 0
        self.stale = 0
        self.late = 0
        self.faulted = 0
        self._seq = 0
        self._rejected = wire.WireDecoder(wire.RecorderControl)
        name = rig.name
        self._status_pub = delivery.status_publisher(session, wire.key(name, "recorder", "status"))
        self._control_sub = session.declare_subscriber(wire.key(name, "recorder", "control"), self._on_control)
        self._token = session.liveliness().declare_token(wire.key(name, "alive", "recorder"))
        self._writer_thread = threading.Thread(target=self._write_loop, name="recorder-writer", daemon=True)

    # -- inputs -----------------------------------------------------------------------------------
    def _on_control(self, sample: zenoh.Sample) -> None:
        msg = self._rejected.try_decode(sample.payload.to_bytes())
        if msg is None:
            return
        if msg.notes:
            self.notes = msg.notes
        self.actions.put(msg.action)

    def _sink(self, episode: int, k: int, t_s: float, frame: dict) -> None:
        self._writes.put(("frame", episode, k, t_s, frame))

    # -- writer thread: every DatasetWriter call happens here, in order ------------------------------
    def _write_loop(self) -> None:
        failed = False
        while True:
            item = self._writes.get()
            kind = item[0]
            if kind == "close":
                return
            try:
                if kind == "begin":
                    failed = False
                    self._current = item[1]
                    self.writer.begin_episode(self.plan.task, metadata=item[2])
                elif kind == "frame":
                    if item[1] == self._current and not failed:
                        self.writer.add_frame(item[4], timestamp_s=item[3])
                elif kind == "end":
                    self._current = -1
                    if failed:
                        self._results.put(("error", "the episode was not saved: a write failed before"))
                        continue
                    self._results.put(
                        ("saved", self.writer.end_episode(success=item[1], notes=item[2], metadata=item[3]))
                    )
                elif kind == "discard":
                    self._current = -1
                    if self.writer.in_episode:
                        self.writer.discard_episode()
                    self._results.put(("discarded", None))
            except Exception as exc:  # noqa: BLE001 - a write error ends the session cleanly
                failed = True
                self._current = -1
                try:
                    if self.writer.in_episode:
                        self.writer.discard_episode()
                except Exception:  # noqa: BLE001 - already failing; the committed episodes are intact
                    pass
                self._results.put(("error", f"{type(exc).__name__}: {exc}"))

    # -- the state machine --------------------------------------------------------------------------
    def _enter(self, phase: wire.RecorderPhase, message: str = "") -> None:
        self.phase, self.phase_t0 = phase, time.monotonic()
        if message:
            self.message = message
        self.publish()

    def _episode_metadata(self) -> dict[str, Any]:
        st = self.telemetry.status()
        rates = {a: round(s.tick_rate_hz, 1) for a in self.rig.arms if (s := self.telemetry.state(a)) is not None}
        return {
            "rig": self.rig.name,
            "mode": st.mode if st is not None else "unknown",
            "feedforward": st.feedforward if st is not None else None,
            "fps": self.fps,
            "agent_rate_hz": rates,
            "coordinator_rate_hz": round(st.rate_hz, 1) if st is not None else None,
            "operator_notes": self.notes,
        }

    def _begin(self) -> None:
        missing = [a for a in self.rig.arms if self.telemetry.state(a) is None]
        if missing:
            self.message = f"waiting for states from {', '.join(missing)} (are their agents running?)"
            self.publish()
            return
        self._episode_token += 1
        self.success, self.frames, self.stale, self.late, self.faulted = True, 0, 0, 0, 0
        self._writes.put(("begin", self._episode_token, self._episode_metadata()))
        self.sampler.begin(self._episode_token)
        self._enter("recording", f"recording episode {self.writer.num_episodes}")

    def _finish(self, save: bool) -> bool:
        """End the episode in progress; True when it was saved."""
        clock = self.sampler.end()
        if clock is None:
            return False
        self.frames, self.stale, self.late, self.faulted = clock.next_k, clock.stale, clock.late, clock.faulted
        if not save or clock.next_k == 0:
            self._writes.put(("discard",))
            self._wait_result()
            self.message = f"discarded episode {self.writer.num_episodes} ({clock.next_k} frames)"
            return False
        self._enter("saving")
        quality = self._quality(clock)
        success = self.success and not quality.flagged
        said = [f"{clock.stale} frames sampled while an arm's state was stale"] if clock.stale else []
        said += [f"{clock.faulted} frames during a fault ({clock.fault})"] if clock.faulted else []
        notes = f"{self.notes} [{'; '.join(said)}]".strip() if said else self.notes
        self._writes.put(("end", success, notes, {"quality": quality.metadata()}))
        kind, value = self._wait_result()
        if kind == "saved":
            self.saved.append(value)
            if quality.flagged:
                verdict = "NOT success" + (" (marked failed)" if not self.success else "")
            else:
                verdict = "success" if self.success else "FAILED (marked failed)"
            detail = quality.summary()
            self.message = f"saved episode {value}: {clock.next_k} frames, {verdict}" + (
                f": {detail}" if detail else ""
            )
            return True
        return False

    def _quality(self, clock: EpisodeClock) -> EpisodeQuality:
        return EpisodeQuality(
            frames=clock.next_k,
            stale=clock.stale,
            late=clock.late,
            faulted=clock.faulted,
            fault=clock.fault,
            max_stale_fraction=self.plan.max_stale_fraction,
        )

    def _wait_result(self) -> tuple[str, Any]:
        kind, value = self._results.get()
        if kind == "error":
            self.error = value
            self.message = f"recording stopped: {value}; the episodes saved before are intact"
        return kind, value

    def _poll_errors(self) -> None:
        """A write error while recording: stop sampling and end the session (phase error)."""
        while True:
            try:
                kind, value = self._results.get_nowait()
            except queue.Empty:
                return
            if kind == "error":
                self.sampler.end()
                self.error = value
                self._enter("error", f"recording stopped: {value}; the episodes saved before are intact")

    def _target_reached(self) -> bool:
        return self.plan.episodes > 0 and len(self.saved) >= self.plan.episodes

    def _after_episode(self) -> None:
        if self.error:
            self._enter("error")
        elif self._target_reached():
            self._enter("done", self.message)
        else:
            self._enter("resetting", self.message)

    def handle(self, action: str) -> None:
        """Apply one action (keyboard, UI or test)."""
        ph = self.phase
        if action == "mark_failed":
            self.success = False
            self.message = "this episode will be saved as failed"
        elif action == "record" and ph in ("idle", "resetting"):
            self._begin()
        elif action == "next" and ph == "recording":
            self._finish(save=True)
            self._after_episode()
        elif action == "next" and ph == "resetting":
            self._begin()
        elif action == "stop" and ph in ("recording", "resetting"):
            if ph == "recording":
                self._finish(save=True)
            self._enter("error" if self.error else "idle", self.message)
        elif action == "discard" and ph == "recording":
            self._finish(save=False)
            self._enter("resetting", self.message + "; recording it again after the reset")
        elif action == "quit":
            if ph == "recording":
                self._finish(save=True)
            self._enter("error" if self.error else "done", self.message)
        self.publish()

    def tick(self) -> None:
        """Timers: end an episode or a reset period when its time is up."""
        elapsed = time.monotonic() - self.phase_t0
        if self.phase == "recording" and self.plan.episode_time_s > 0 and elapsed >= self.plan.episode_time_s:
            self._finish(save=True)
            self._after_episode()
        elif self.phase == "resetting" and elapsed >= self.plan.reset_time_s:
            self._begin()
        elif self.phase == "idle" and not self.plan.start_idle and not self.saved and self._episode_token == 0:
            self._begin()  # the first episode starts as soon as every arm is heard

    # -- status -------------------------------------------------------------------------------------
    def status(self) -> wire.RecorderStatus:
        clock = self.sampler.clock
        self._seq += 1
        phase_time = {"recording": self.plan.episode_time_s, "resetting": self.plan.reset_time_s}.get(self.phase, 0.0)
        return wire.RecorderStatus(
            seq=self._seq,
            stamp_ns=rig_clock.now_ns(),
            rig=self.rig.name,
            dataset=str(self.writer.root),
            task=self.plan.task,
            phase=self.phase,
            episode_index=self.writer.num_episodes,
            episodes_saved=len(self.saved),
            episodes_total=self.writer.num_episodes,
            episodes_target=self.plan.episodes,
            elapsed_s=round(time.monotonic() - self.phase_t0, 2),
            phase_time_s=phase_time,
            frames=clock.next_k if clock is not None else self.frames,
            fps=float(self.fps),
            success=self.success,
            stale_frames=clock.stale if clock is not None else self.stale,
            message=self.message,
            late_frames=clock.late if clock is not None else self.late,
            fault_frames=clock.faulted if clock is not None else self.faulted,
            max_stale_fraction=self.plan.max_stale_fraction,
            quality="; ".join(self._quality(clock).reasons()) if clock is not None else "",
        )

    def publish(self) -> None:
        st = self.status()
        self._status_pub.put(wire.encode(st))
        if self.on_status is not None:
            self.on_status(st)

    # -- lifecycle ----------------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> int:
        """Record until done, quit, an error or ``stop``; 0 on success, 1 after a write error."""
        for cam in self.cameras.values():
            cam.start()
        self._writer_thread.start()
        self.sampler.start()
        if self.writer.recovered:
            self.message = self.writer.recovered
        self._enter(
            "idle",
            self.message
            or ("press Record (UI) or space to start" if self.plan.start_idle else "waiting for every arm's state"),
        )
        next_status = 0.0
        try:
            while self.phase not in ("done", "error") and not stop.is_set():
                try:
                    self.handle(self.actions.get(timeout=0.02))
                except queue.Empty:
                    pass
                self._poll_errors()
                if self.phase in ("done", "error"):
                    break
                self.tick()
                if time.monotonic() >= next_status:
                    self.publish()
                    next_status = time.monotonic() + STATUS_PERIOD_S
            if stop.is_set() and self.phase == "recording":
                self._finish(save=True)  # Ctrl+C: keep what was recorded
                self._enter("error" if self.error else "done", self.message)
            return 1 if self.error else 0
        finally:
            self.close()

    def close(self) -> None:
        """Idempotent: stop sampling, drain the writer, close the dataset and the cameras."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        self.sampler.end()
        self.sampler.close()
        if self._writer_thread.is_alive():
            if self.writer.in_episode:
                self._writes.put(("discard",))
            self._writes.put(("close",))
            self._writer_thread.join(timeout=30.0)
        self.writer.close()
        for cam in self.cameras.values():
            cam.stop()
        self.telemetry.close()
        for entity in (self._control_sub, self._status_pub, self._token):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - the session may already be closing
                pass
