"""A camera with no hardware for LeRobot's OpenCVCamera: a named pipe fed with YUV4MPEG2 frames.

LeRobot 0.4.4's OpenCVCamera takes a path (``index_or_path``). On a plain video file its read
thread decodes the whole file at once and stops at its end, so a recording loop soon finds no
camera; a pipe written at the camera's rate is read at that rate, like a camera. The frames are a
moving gradient whose first pixel counts the frames (mod 256), so a test can tell them apart.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from pathlib import Path

import numpy as np


class CameraFeed:
    """Writes ``width`` x ``height`` frames at ``fps`` into the named pipe ``path`` while a reader
    has it open; one reader per feed (a second opener would start mid-stream)."""

    def __init__(self, path: Path, width: int, height: int, fps: int) -> None:
        self.path = path
        self.width, self.height, self.fps = width, height, fps
        self.frames = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera-feed-{path.name}", daemon=True)
        os.mkfifo(path)

    def start(self) -> CameraFeed:
        self._thread.start()
        return self

    def _open(self) -> int | None:
        while not self._stop.is_set():
            try:
                return os.open(self.path, os.O_WRONLY | os.O_NONBLOCK)
            except OSError as exc:
                if exc.errno != errno.ENXIO:  # ENXIO: no reader yet
                    raise
            time.sleep(0.05)
        return None

    def _run(self) -> None:
        while (fd := self._open()) is not None:
            os.set_blocking(fd, True)
            try:
                os.write(fd, f"YUV4MPEG2 W{self.width} H{self.height} F{self.fps}:1 Ip A1:1 C444\n".encode())
                ramp = np.tile(np.arange(self.width, dtype=np.uint8), (self.height, 1))
                chroma = np.full((self.height, self.width), 128, np.uint8).tobytes() * 2
                next_t = time.monotonic()
                while not self._stop.is_set():
                    luma = ramp + np.uint8(self.frames % 256)
                    luma[0, 0] = self.frames % 256
                    os.write(fd, b"FRAME\n" + luma.tobytes() + chroma)
                    self.frames += 1
                    next_t += 1.0 / self.fps
                    time.sleep(max(0.0, next_t - time.monotonic()))
            except BrokenPipeError:
                pass  # the reader closed it
            finally:
                os.close(fd)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.path.unlink(missing_ok=True)
