"""A userspace TCP relay that holds every chunk for a set delay (this kernel has no ``tc netem``).

Listens on ``--listen HOST:PORT``, relays each accepted connection to
``--target HOST:PORT``, and delivers every chunk it reads ``delay_ms`` after it
arrived, in order, in both directions (so a round trip gains twice the delay).
The delay can be changed while running: write ``delay MS`` lines to its stdin.
It stops by itself after ``--max-seconds`` or when its stdin closes (the test
that started it is gone), and prints ``delay_proxy ready`` once listening.

Run it inside a namespace so that it delays one machine's link:
``ip netns exec NS python tests/support/delay_proxy.py --listen 127.0.0.1:7448 --target 10.213.1.1:7447``.
"""

from __future__ import annotations

import argparse
import collections
import selectors
import signal
import socket
import sys
import threading
import time


class Relay:
    """Accepts connections and pumps both directions through delay lines, in one thread (selectors)."""

    def __init__(self, listen: tuple[str, int], target: tuple[str, int], delay_ms: float) -> None:
        self.target = target
        self.delay_s = delay_ms / 1e3
        self.stop = threading.Event()
        self.server = socket.create_server(listen)
        self.server.setblocking(False)
        self.connections = 0
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.server, selectors.EVENT_READ, None)
        # per source socket: (destination socket, queue of (due, bytes))
        self.lines: dict[socket.socket, tuple[socket.socket, collections.deque]] = {}

    def _accept(self) -> None:
        client, _ = self.server.accept()
        try:
            upstream = socket.create_connection(self.target, timeout=3.0)
        except OSError as exc:
            print(f"delay_proxy cannot reach {self.target[0]}:{self.target[1]}: {exc}", flush=True)
            client.close()
            return
        self.connections += 1
        print(f"delay_proxy connection {self.connections}", flush=True)
        for a, b in ((client, upstream), (upstream, client)):
            a.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            a.setblocking(True)  # sends block (bounded by the peer's window), reads are selected
            self.lines[a] = (b, collections.deque())
            self.sel.register(a, selectors.EVENT_READ, None)

    def _close(self, s: socket.socket) -> None:
        for x in (s, self.lines.get(s, (None,))[0]):
            if x is None or x not in self.lines:
                continue
            self.sel.unregister(x)
            self.lines.pop(x)
            x.close()

    def _flush(self, now: float) -> float | None:
        """Send what is due; the time until the next chunk is due (None: nothing waiting)."""
        nxt = None
        for src, (dst, q) in list(self.lines.items()):
            try:
                while q and q[0][0] <= now:
                    dst.sendall(q.popleft()[1])
            except OSError:
                self._close(src)
                continue
            if q:
                nxt = q[0][0] - now if nxt is None else min(nxt, q[0][0] - now)
        return nxt

    def serve(self) -> None:
        timeout = 0.2
        while not self.stop.is_set():
            for key, _ in self.sel.select(timeout):
                s = key.fileobj
                if s is self.server:
                    self._accept()
                    continue
                if s not in self.lines:
                    continue
                try:
                    data = s.recv(65536)
                except OSError:
                    data = b""
                if not data:
                    self._close(s)
                    continue
                self.lines[s][1].append((time.monotonic() + self.delay_s, data))
            nxt = self._flush(time.monotonic())
            timeout = 0.2 if nxt is None else max(0.0, min(nxt, 0.2))


def _addr(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--listen", required=True, type=_addr, help="HOST:PORT to accept on")
    p.add_argument("--target", required=True, type=_addr, help="HOST:PORT to relay to")
    p.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay per direction")
    p.add_argument("--max-seconds", type=float, default=300.0, help="stop by itself after this long")
    a = p.parse_args(argv)
    relay = Relay(a.listen, a.target, a.delay_ms)
    threading.Thread(target=relay.serve, daemon=True).start()

    def control() -> None:
        for text in sys.stdin:
            f = text.split()
            if len(f) == 2 and f[0] == "delay":
                relay.delay_s = float(f[1]) / 1e3
                print(f"delay_proxy delay {f[1]} ms", flush=True)
        relay.stop.set()  # stdin closed: whoever started us is gone

    threading.Thread(target=control, daemon=True).start()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: relay.stop.set())
    print(f"delay_proxy ready {a.listen[0]}:{a.listen[1]} -> {a.target[0]}:{a.target[1]} {a.delay_ms:g} ms", flush=True)
    relay.stop.wait(a.max_seconds)
    relay.stop.set()
    relay.server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
