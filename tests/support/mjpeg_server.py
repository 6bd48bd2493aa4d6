"""A small MJPEG-over-HTTP stream on loopback for camera tests: a real source for OpenCV's
FFmpeg backend that can be "unplugged" (stopped) and "plugged back in" (started on the same port)."""

from __future__ import annotations

import http.server
import socketserver
import threading
import time

import cv2
import numpy as np


class _Server(socketserver.ThreadingTCPServer):
    allow_reuse_address = True
    daemon_threads = True


class MjpegStream:
    """``http://127.0.0.1:<port>/stream.mjpg``: 64x48 frames at ``fps`` while running."""

    def __init__(self, fps: float = 20.0) -> None:
        self.fps = fps
        self.port = 0
        self._server: _Server | None = None
        self._stop = threading.Event()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}/stream.mjpg"

    def start(self) -> MjpegStream:
        stream = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "multipart/x-mixed-replace; boundary=frame")
                self.end_headers()
                i = 0
                try:
                    while not stream._stop.is_set():
                        img = np.zeros((48, 64, 3), np.uint8)
                        img[:, : i % 64] = 200
                        jpg = cv2.imencode(".jpg", img)[1].tobytes()
                        self.wfile.write(
                            b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(jpg)
                            + jpg
                            + b"\r\n"
                        )
                        i += 1
                        time.sleep(1.0 / stream.fps)
                except (BrokenPipeError, ConnectionResetError):
                    pass

            def log_message(self, *args) -> None:
                pass

        self._stop.clear()
        self._server = _Server(("127.0.0.1", self.port), Handler)
        self.port = self._server.server_address[1]
        threading.Thread(target=self._server.serve_forever, daemon=True).start()
        return self

    def stop(self) -> None:
        """Unplug: end every open stream and stop listening."""
        self._stop.set()
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None
