"""Frames on a fixed time grid from the faster control loop: the recorder's one clock.

Episode frame ``k`` is sampled at ``t0 + k / fps`` (``time.monotonic``) from the newest
states (zero-order hold) and the newest camera frames; its timestamp in the dataset is
exactly ``k / fps``, as LeRobot expects, whatever the jitter of the sampler thread. A
sampler that falls behind (a loaded machine) fills every grid slot it missed from the
newest data and counts them as ``late``: an episode has no gaps and no bursts of stale
frames at made-up times. A frame taken while an arm's newest state is older than
``stale_s`` is counted as ``stale``, one taken while an arm reports a latched fault as
``faulted`` (the recorder stores the counts with the episode and judges it by them:
server/recording/quality.py).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from agents import messages as wire
from server.recording.cameras import Camera
from server.recording.features import Layout
from server.ui.telemetry import Telemetry


@dataclass
class EpisodeClock:
    """Grid of one episode: frame k at ``t0_s + k / fps`` on ``time.monotonic``."""

    t0_s: float
    fps: int
    episode: int
    next_k: int = 0
    late: int = 0
    stale: int = 0
    faulted: int = 0
    fault: str = ""
    """The first fault seen in the episode ("arm: text"), empty without one."""

    def due(self, now_s: float) -> int:
        """Frames due by ``now_s`` (the slot at now included)."""
        return max(0, int((now_s - self.t0_s) * self.fps + 1e-6) + 1 - self.next_k)


FAULT_TEXT_CHARS = 160
"""A fault's text in the counts is its first line cut to this: the status and the save message stay
short (a bus error's full text runs to thousands of characters, and wire texts end at 4096)."""


def fault_text(states: dict[str, wire.ArmState]) -> str:
    """The fault in force: the first arm's latched ``fault``; empty when none. (Not the coordinator's
    ``faults``: they are its gate-off reasons, stale states and STOP among them.)"""
    text = next((f"{arm}: {st.fault}" for arm, st in states.items() if st.fault), "")
    lines = text.strip().splitlines()
    first = lines[0] if lines else ""
    return first if len(first) <= FAULT_TEXT_CHARS else first[: FAULT_TEXT_CHARS - 1] + "…"


class FrameSampler:
    """A thread that, while an episode runs, hands ``(episode, k, timestamp_s, frame)`` to ``sink``.

    ``episode`` is the token given to :meth:`begin`: a frame computed just before :meth:`end`
    may reach the sink after it, and the sink drops frames of an episode that is over."""

    def __init__(
        self,
        telemetry: Telemetry,
        layout: Layout,
        cameras: dict[str, Camera],
        fps: int,
        sink: Callable[[int, int, float, dict[str, np.ndarray]], None],
        stale_s: float,
    ) -> None:
        self.telemetry = telemetry
        self.layout = layout
        self.cameras = cameras
        self.fps = fps
        self.sink = sink
        self.stale_s = stale_s
        self._lock = threading.Lock()
        self._clock: EpisodeClock | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="recorder-sampler", daemon=True)
        self._blank = {
            name: np.zeros(layout.features[f"observation.images.{name}"].shape, dtype=np.uint8)
            for name in layout.cameras
        }

    def start(self) -> FrameSampler:
        self._thread.start()
        return self

    def begin(self, episode: int) -> None:
        """Start a new episode's grid now."""
        with self._lock:
            self._clock = EpisodeClock(t0_s=time.monotonic(), fps=self.fps, episode=episode)

    def end(self) -> EpisodeClock | None:
        """Stop sampling; the finished episode's clock (frames, late and stale counts)."""
        with self._lock:
            clock, self._clock = self._clock, None
        return clock

    @property
    def clock(self) -> EpisodeClock | None:
        with self._lock:
            return self._clock

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def snapshot(self) -> tuple[dict[str, np.ndarray], bool, str]:
        """One frame from the newest data, whether an arm's state was stale, and the fault an arm
        reported then (empty without one)."""
        t = self.telemetry
        newest = {a: t.state(a) for a in self.telemetry.rig.arms}
        missing = [a for a, s in newest.items() if s is None]
        if missing:
            raise KeyError(f"no state from {', '.join(missing)} yet")
        states = {a: s for a, s in newest.items() if s is not None}
        for cam in self.cameras.values():
            for arm, st in states.items():
                cam.update_state(arm, np.asarray(st.q_rad))
        frame = self.layout.frame(states, t.status())
        for name, cam in self.cameras.items():
            latest = cam.latest()
            frame[f"observation.images.{name}"] = latest.image if latest is not None else self._blank[name]
        ages = [t.state_age_s(a) for a in states]
        stale = any(age is None or age > self.stale_s for age in ages)
        return frame, stale, fault_text(states)

    def _run(self) -> None:
        period = 1.0 / self.fps
        while not self._stop.is_set():
            with self._lock:
                clock = self._clock
                n_due = clock.due(time.monotonic()) if clock is not None else 0
                if clock is not None and n_due:
                    first = clock.next_k
                    clock.next_k += n_due
                    clock.late += n_due - 1
            if clock is not None and n_due:
                frame, stale, fault = self.snapshot()
                if stale or fault:
                    with self._lock:
                        clock.stale += n_due if stale else 0
                        if fault:
                            clock.faulted += n_due
                            clock.fault = clock.fault or fault
                for k in range(first, first + n_due):
                    self.sink(clock.episode, k, k / self.fps, frame)
            with self._lock:
                clock = self._clock
                wake = (clock.t0_s + clock.next_k / self.fps) if clock is not None else time.monotonic() + period
            self._stop.wait(max(0.0, wake - time.monotonic()))
