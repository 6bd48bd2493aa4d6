"""Cameras recorded with the demonstrations: OpenCV devices and a synthetic view of the emulated scene.

One :class:`Camera` per ``[cameras.NAME]`` of the rig config (:func:`open_cameras`).
Every camera captures on its own thread at its ``fps`` and keeps only the newest
frame, so :meth:`Camera.latest` never blocks: the recorder samples it at the
dataset rate. A frame is ``CameraFrame(stamp_ns, image)`` with ``stamp_ns`` from
``time.time_ns()`` at capture (the joint data's clock) and ``image`` an
``(height_px, width_px, 3)`` uint8 RGB array (read-only: frames are shared).

- :class:`OpenCVCamera` (``kind = "opencv"``): ``cv2.VideoCapture(device)``; the
  device is an index ("0"), a path (/dev/video0, /dev/v4l/by-id/..., a video file)
  or a stream URL. Frames are converted from OpenCV's BGR and resized to the
  configured size if the device delivers another one.
- :class:`SyntheticCamera` (``kind = "synthetic"``): renders the rig's arms
  (:mod:`server.recording.render`) at the newest joint positions given to
  :meth:`Camera.update_state`; before the first update an arm stands at its
  emulator start pose (``sim.urdf_arm.q0_rad``, else zeros).

A camera that delivers no frame for more than ``stale_after_s`` (1 s) is *stale*:
:meth:`latest` still returns the last frame, ``stale`` is True and ``error`` says why.
A live OpenCV source that stops delivering (unplugged, a stream that dropped) is released
and reopened every second until it answers again (``reopens`` counts it); a file that
ended stays stale.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from agents.config import CameraConfig, RigConfig
from agents.errors import IgbtError
from server.ui.placement import Placement

if TYPE_CHECKING:
    from server.recording.render import SceneRenderer

STALE_AFTER_S = 1.0
REOPEN_AFTER_FAILURES = 10
"""A live source (device or stream, not a file) whose read() failed this often in a row (about
a second) is released and reopened: a camera unplugged and plugged back in comes back."""
REOPEN_EVERY_S = 1.0


class CameraError(IgbtError):
    """A camera cannot be opened or configured; the message names the camera, the device and the fix."""


@dataclass(frozen=True, slots=True)
class CameraFrame:
    stamp_ns: int
    """``time.time_ns()`` at capture."""
    image: np.ndarray
    """(height_px, width_px, 3) uint8 RGB, read-only."""


class Camera:
    """A camera with a capture thread and a one-frame mailbox (base class)."""

    kind = "camera"

    def __init__(self, name: str, config: CameraConfig, stale_after_s: float = STALE_AFTER_S) -> None:
        self.name = name
        self.config = config
        self.width_px = config.width_px
        self.height_px = config.height_px
        self.fps = float(config.fps)
        self.stale_after_s = stale_after_s
        self.frames = 0
        """Frames delivered so far."""
        self._lock = threading.Lock()
        self._frame: CameraFrame | None = None
        self._last_mono = 0.0
        self._problem: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._new = threading.Condition(self._lock)

    # -- the recorder's side ------------------------------------------------------------------
    def latest(self) -> CameraFrame | None:
        """The newest frame (None before the first one); never blocks on the device."""
        return self._frame

    def wait_frame(self, timeout_s: float = 2.0, after_ns: int = -1) -> CameraFrame | None:
        """Block until a frame newer than ``after_ns`` exists (or ``timeout_s`` passes); the newest frame."""
        deadline = time.monotonic() + timeout_s
        with self._new:
            while self._frame is None or self._frame.stamp_ns <= after_ns:
                left = deadline - time.monotonic()
                if left <= 0 or not self.running:
                    break
                self._new.wait(min(left, 0.1))
            return self._frame

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def stale(self) -> bool:
        """No frame for more than ``stale_after_s`` (or the capture thread ended)."""
        if self._thread is None or self._stop.is_set():
            return False
        return not self.running or time.monotonic() - self._last_mono > self.stale_after_s

    @property
    def error(self) -> str | None:
        """Why the camera is stale (None while frames arrive)."""
        if not self.stale:
            return None
        age = time.monotonic() - self._last_mono
        what = "no frame yet" if self._frame is None else f"no frame for {age:.1f} s"
        why = f" ({self._problem})" if self._problem else ""
        return f"camera {self.name!r} ({self.describe()}): {what}{why}; {self.hint()}"

    def update_state(self, arm: str, q_rad: np.ndarray) -> None:
        """The newest joint positions of ``arm`` (only the synthetic camera uses them)."""

    def start(self) -> None:
        """Open the device (or set up the renderer) and start capturing; CameraError if it cannot."""
        if self.running and not self._stop.is_set():
            return
        if self._thread is not None and self.running:  # stopped but its thread is still leaving (a blocked read())
            self._thread.join(timeout=2.0)
            if self.running:
                raise CameraError(
                    f"camera {self.name!r} ({self.describe()}): still stopping (its capture thread "
                    f"is blocked); {self.hint()}"
                )
        self._open()
        self._stop.clear()
        self._last_mono = time.monotonic()
        self._thread = threading.Thread(target=self._run_guarded, name=f"camera-{self.name}", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop capturing and release the device; idempotent."""
        self._stop.set()
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=max(2.0, 3.0 / self.fps))
        self._close()

    # -- the capture thread's side --------------------------------------------------------------
    def _publish(self, image: np.ndarray, stamp_ns: int) -> None:
        image.flags.writeable = False
        with self._new:
            self._frame = CameraFrame(stamp_ns=stamp_ns, image=image)
            self._last_mono = time.monotonic()
            self._problem = None
            self.frames += 1
            self._new.notify_all()

    def _run_guarded(self) -> None:
        try:
            self._run()
        except Exception as exc:  # noqa: BLE001 - the thread ends; `stale`/`error` report it
            self._problem = f"capture thread failed: {type(exc).__name__}: {exc}"

    # -- per kind ---------------------------------------------------------------------------------
    def describe(self) -> str:
        return self.kind

    def hint(self) -> str:
        return "check the camera"

    def _open(self) -> None:
        raise NotImplementedError

    def _run(self) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        pass


def parse_device(device: str) -> int | str:
    """``"0"`` -> 0 (a V4L2 index); anything else stays a path or URL."""
    text = device.strip()
    return int(text) if text.isdigit() else text


class OpenCVCamera(Camera):
    """A real camera (or a video file / stream) through ``cv2.VideoCapture``."""

    kind = "opencv"

    def __init__(self, name: str, config: CameraConfig, stale_after_s: float = STALE_AFTER_S) -> None:
        super().__init__(name, config, stale_after_s)
        self.device = parse_device(config.device)
        self._cap: cv2.VideoCapture | None = None
        self.reopens = 0
        """Times the source was lost and opened again."""
        self.source_size: tuple[int, int] | None = None
        """(width, height) the device delivers (frames are resized from it when it differs)."""

    @property
    def _node(self) -> str | None:
        """The device node behind the source, if it is a local V4L2 device."""
        if isinstance(self.device, int):
            return f"/dev/video{self.device}"
        return self.device if self.device.startswith("/dev/") else None

    @property
    def _is_file(self) -> bool:
        return isinstance(self.device, str) and "://" not in self.device and self._node is None

    def describe(self) -> str:
        node = self._node
        return f"device {self.config.device!r}" + (f" = {node}" if node and node != self.config.device else "")

    def hint(self) -> str:
        if self._is_file:
            return "the video file has ended or cannot be read"
        if self._node:
            return "is it still plugged in and not used by another program? `v4l2-ctl --list-devices` lists the cameras"
        return "is the stream reachable?"

    def _open(self) -> None:
        node = self._node
        where = f"camera {self.name!r} (cameras.{self.name}.device = {self.config.device!r})"
        if node is not None and not os.path.exists(node):
            raise CameraError(
                f"{where}: no {node}: is the camera plugged in? `v4l2-ctl --list-devices` lists the "
                f"cameras and their /dev/video* nodes; set cameras.{self.name}.device to one of them "
                "(a /dev/v4l/by-id/... path stays the same across reboots)"
            )
        if node is not None and not os.access(node, os.R_OK | os.W_OK):
            raise CameraError(
                f"{where}: {node} exists but this user may not open it: add yourself to the video "
                "group (`sudo usermod -aG video $USER`, then log in again)"
            )
        if self._is_file and not Path(str(self.device)).exists():
            raise CameraError(
                f'{where}: no such file {self.device!r}; give a camera index ("0"), a /dev/video* '
                "path, a video file or a stream URL"
            )
        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            cap.release()
            raise CameraError(
                f"{where}: OpenCV could not open it; is it used by another program "
                f"(`fuser {node}`)? Is it a capture device (`v4l2-ctl --list-devices`)?"
                if node
                else f"{where}: OpenCV could not open it; check that the file or stream plays (e.g. `ffprobe` on it)"
            )
        if not self._is_file:  # ask the device for the configured format; frames are resized if it refuses
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width_px)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height_px)
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        self._cap = cap

    def _run(self) -> None:
        try:
            self._capture()
        finally:  # the thread owns the capture once started
            cap, self._cap = self._cap, None
            if cap is not None:
                cap.release()

    def _capture(self) -> None:
        period = 1.0 / self.fps
        next_t = time.monotonic()
        failures = 0
        while not self._stop.is_set() and self._cap is not None:
            ok, bgr = self._cap.read()
            stamp_ns = time.time_ns()
            if ok and bgr is not None and bgr.size:
                failures = 0
                self._publish(self._convert(bgr), stamp_ns)
            else:
                failures += 1
                self._problem = f"read() failed {failures} times in a row"
                if not self._is_file and failures >= REOPEN_AFTER_FAILURES:
                    self._reopen()
                    failures = 0
                    continue
                if self._stop.wait(min(0.1, period)):
                    break
            if self._is_file:  # a file plays as fast as it decodes: pace it at the camera's fps
                next_t += period
                delay = next_t - time.monotonic()
                if delay > 0:
                    self._stop.wait(delay)
                else:
                    next_t = time.monotonic()

    def _reopen(self) -> None:
        """Release the lost source and open it again every REOPEN_EVERY_S until it answers (or stop)."""
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()
        while not self._stop.wait(REOPEN_EVERY_S):
            try:
                self._open()
            except CameraError as exc:
                self._problem = f"lost; reopening it every {REOPEN_EVERY_S:g} s: {exc}"
                continue
            self.reopens += 1
            return

    def _convert(self, bgr: np.ndarray) -> np.ndarray:
        if bgr.ndim == 2 or bgr.shape[2] == 1:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
        elif bgr.shape[2] == 4:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGRA2RGB)
        else:
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        h, w = rgb.shape[:2]
        self.source_size = (w, h)
        if (w, h) != (self.width_px, self.height_px):
            shrink = w > self.width_px and h > self.height_px
            rgb = cv2.resize(
                rgb, (self.width_px, self.height_px), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            )
        return rgb

    def _close(self) -> None:
        # A started thread releases the capture itself when it leaves (never under a blocked read()).
        if self._thread is None and self._cap is not None:
            self._cap.release()
            self._cap = None


class SyntheticCamera(Camera):
    """A rendering of the rig's arms at their newest joint positions (emulated rigs, or a view of a real one)."""

    kind = "synthetic"

    def __init__(
        self,
        name: str,
        config: CameraConfig,
        rig: RigConfig,
        placements: dict[str, Placement] | None = None,
        stale_after_s: float = STALE_AFTER_S,
    ) -> None:
        super().__init__(name, config, stale_after_s)
        self.rig = rig
        self.placements = placements
        wanted = list(config.arms) or list(rig.arms)
        no_urdf = [a for a in wanted if rig.arm(a).urdf is None]
        if config.arms and no_urdf:
            raise CameraError(
                f"camera {name!r}: arm {no_urdf[0]!r} has no urdf, so the synthetic camera cannot "
                f"draw it; set arms.{no_urdf[0]}.urdf or leave it out of cameras.{name}.arms"
            )
        self.arms = [a for a in wanted if a not in no_urdf]
        """The arms drawn (every arm with a URDF when the config lists none)."""
        if not self.arms:
            raise CameraError(
                f"camera {name!r}: no arm of rig {rig.name!r} has a urdf, so there is nothing to "
                "draw; give the arms a urdf or remove the synthetic camera"
            )
        self.renderer: SceneRenderer | None = None
        self._q: dict[str, np.ndarray] = {}
        for a in self.arms:
            sim = rig.arm(a).sim
            q0 = sim.urdf_arm.q0_rad if sim.world == "urdf_arm" and sim.urdf_arm is not None else None
            self._q[a] = np.asarray(q0 if q0 is not None else np.zeros(rig.arm(a).n_joints), dtype=np.float64)
        self._version = 0
        self.renders = 0
        """Frames actually rendered (a frame whose joint positions did not change reuses the last image)."""

    def describe(self) -> str:
        return f"synthetic view of {', '.join(self.arms)}"

    def hint(self) -> str:
        return "the renderer stopped; see the log"

    def update_state(self, arm: str, q_rad: np.ndarray) -> None:
        old = self._q.get(arm)
        if old is None:
            return
        q = np.array(q_rad, dtype=np.float64)
        if q.shape != old.shape:
            raise CameraError(
                f"camera {self.name!r}: {q.shape[0] if q.ndim else 0} joint positions for arm "
                f"{arm!r}, which has {old.shape[0]} joints"
            )
        self._q[arm] = q  # one reference swap: the render thread reads whole arrays
        self._version += 1

    def _open(self) -> None:
        self._renderer()

    def _renderer(self) -> SceneRenderer:
        if self.renderer is None:
            from server.recording.render import SceneRenderer  # imports viser (the UI's scene helpers)

            self.renderer = SceneRenderer(self.rig, self.config, self.arms, self.placements)
        return self.renderer

    def render_now(self) -> np.ndarray:
        """Render one image from the newest joint positions, on the caller's thread (tests, snapshots)."""
        return self._renderer().render(dict(self._q))

    def _run(self) -> None:
        period = 1.0 / self.fps
        next_t = time.monotonic()
        renderer = self._renderer()  # made by start()
        seen, image = -1, None
        while not self._stop.is_set():
            stamp_ns = time.time_ns()
            version = self._version
            if image is None or version != seen:
                image = renderer.render(dict(self._q))
                seen = version
                self.renders += 1
            self._publish(image, stamp_ns)
            next_t += period
            delay = next_t - time.monotonic()
            if delay < -period:  # fell behind (a loaded machine): skip the missed ticks
                next_t = time.monotonic()
                delay = 0.0
            if delay > 0 and self._stop.wait(delay):
                break


def open_cameras(
    rig: RigConfig, placements: dict[str, Placement] | None = None, stale_after_s: float = STALE_AFTER_S
) -> dict[str, Camera]:
    """One (not yet started) camera per ``[cameras.NAME]`` of the rig; CameraError names a bad one."""
    cams: dict[str, Camera] = {}
    for name, cfg in rig.cameras.items():
        if cfg.kind == "synthetic":
            cams[name] = SyntheticCamera(name, cfg, rig, placements, stale_after_s)
        else:
            cams[name] = OpenCVCamera(name, cfg, stale_after_s)
    return cams
