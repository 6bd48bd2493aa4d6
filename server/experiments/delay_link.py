"""A TCP relay in a thread that holds every chunk for a set delay, per direction.

``igbt experiment pair --delay-ms`` puts the follower agent behind it: the agent connects (as
a Zenoh client) to the relay, the relay to the router. Chunks from the agent to the router
(the follower's states) wait ``up_ms``, chunks from the router to the agent (its commands)
``down_ms``, in order. This kernel has no ``tc netem``, hence userspace. Delay only: no loss,
no jitter (the network bench of issue 16 part 3 models those).
"""

from __future__ import annotations

import collections
import selectors
import socket
import threading
import time


class DelayLink:
    """Listen on 127.0.0.1 (a free port), relay each connection to ``target`` through delay lines."""

    def __init__(self, target: tuple[str, int], *, up_ms: float, down_ms: float) -> None:
        for name, v in (("up_ms", up_ms), ("down_ms", down_ms)):
            if not 0.0 <= v <= 5000.0:
                raise ValueError(f"DelayLink {name}={v} must be within 0..5000 ms")
        self.target = target
        self.up_s, self.down_s = up_ms / 1e3, down_ms / 1e3
        self.server = socket.create_server(("127.0.0.1", 0))
        self.server.setblocking(False)
        self.port = self.server.getsockname()[1]
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.server, selectors.EVENT_READ, None)
        # per source socket: (destination, delay, queue of (due, bytes))
        self.lines: dict[socket.socket, tuple[socket.socket, float, collections.deque]] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="delay-link", daemon=True)
        self.connections = 0

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def start(self) -> DelayLink:
        self._thread.start()
        return self

    def _accept(self) -> None:
        client, _ = self.server.accept()
        try:
            upstream = socket.create_connection(self.target, timeout=3.0)
        except OSError:
            client.close()
            return
        self.connections += 1
        for a, b, delay in ((client, upstream, self.up_s), (upstream, client, self.down_s)):
            a.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            a.setblocking(True)
            self.lines[a] = (b, delay, collections.deque())
            self.sel.register(a, selectors.EVENT_READ, None)

    def _close(self, s: socket.socket) -> None:
        pair = self.lines.get(s)
        for x in (s, pair[0] if pair else None):
            if x is None or x not in self.lines:
                continue
            self.sel.unregister(x)
            self.lines.pop(x)
            x.close()

    def _flush(self, now: float) -> float | None:
        nxt = None
        for src, (dst, _, q) in list(self.lines.items()):
            try:
                while q and q[0][0] <= now:
                    dst.sendall(q.popleft()[1])
            except OSError:
                self._close(src)
                continue
            if q:
                nxt = q[0][0] - now if nxt is None else min(nxt, q[0][0] - now)
        return nxt

    def _serve(self) -> None:
        timeout = 0.05
        while not self._stop.is_set():
            for key, _ in self.sel.select(timeout):
                s = key.fileobj
                if s is self.server:
                    self._accept()
                    continue
                assert isinstance(s, socket.socket)
                if s not in self.lines:
                    continue
                try:
                    data = s.recv(65536)
                except OSError:
                    data = b""
                if not data:
                    self._close(s)
                    continue
                _, delay, q = self.lines[s]
                q.append((time.monotonic() + delay, data))
            nxt = self._flush(time.monotonic())
            timeout = 0.05 if nxt is None else max(0.0, min(0.05, nxt))

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        for s in list(self.lines):
            self._close(s)
        self.sel.close()
        self.server.close()

    def __enter__(self) -> DelayLink:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
