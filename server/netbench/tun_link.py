"""An impaired network link between two network namespaces: two TUN devices and a relay.

Run as a process (``python -m server.netbench.tun_link``, started by
:meth:`server.netbench.netns.Topology.impaired_link`). It creates a TUN device for each end,
moves each into its namespace with a point-to-point address, and copies every IP packet from one
device to the other through a :class:`server.netbench.impairment.Direction`, so each direction
has its own delay, jitter, loss, duplication, reordering and bandwidth cap
(server/netbench/impairment.py). Unlike a relay of TCP bytes it works below TCP and UDP: TCP
meets real losses and retransmits, UDP loses datagrams, and both see the same delay.

Control is one JSON object per line on stdin:

- ``{"a_to_b": {...}, "b_to_a": {...}}``: new impairments (either may be left out), fields of
  :class:`~server.netbench.impairment.Impairment`; answered ``{"ok": true}`` or ``{"error": "..."}``.
- ``{"stats": true}``: answered with the packets each direction saw, by fate.

It prints ``{"ready": true, ...}`` once both ends are up, and exits (taking both devices with it)
when stdin closes, so a link never outlives the process that made it.
"""

from __future__ import annotations

import argparse
import fcntl
import heapq
import itertools
import json
import os
import random
import select
import struct
import subprocess
import sys
import time

import msgspec

from server.netbench.impairment import Direction, Impairment

TUNSETIFF = 0x400454CA
IFF_TUN, IFF_NO_PI = 0x0001, 0x1000
MAX_PACKET_BYTES = 65_535


def open_tun(name: str) -> int:
    """A file descriptor of a new TUN device ``name`` (IP packets, no packet-info header)."""
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    try:
        fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    except OSError:
        os.close(fd)
        raise
    return fd


def _ip(*argv: str) -> None:
    proc = subprocess.run(["ip", *argv], capture_output=True, text=True, timeout=10)
    if proc.returncode != 0:
        raise RuntimeError(f"ip {' '.join(argv)} failed: {proc.stderr.strip()}")


def place(dev: str, ns: str, addr: str, peer: str, mtu: int) -> None:
    """Move ``dev`` into namespace ``ns`` with ``addr`` and a point-to-point route to ``peer``."""
    _ip("link", "set", dev, "netns", ns)
    _ip("-n", ns, "addr", "add", addr, "peer", f"{peer}/32", "dev", dev)
    _ip("-n", ns, "link", "set", dev, "mtu", str(mtu), "up")


class Relay:
    """Copies packets between two TUN file descriptors through one :class:`Direction` each way."""

    def __init__(self, fd_a: int, fd_b: int, a_to_b: Direction, b_to_a: Direction) -> None:
        self.fds = (fd_a, fd_b)
        self.dirs = (a_to_b, b_to_a)
        self._held: list[tuple[float, int, int, bytes]] = []
        """(release time, order, destination fd, packet): a heap of packets in flight."""
        self._order = itertools.count()
        self.write_errors = 0

    def step(self, timeout_s: float, control_fd: int | None = None) -> bool:
        """Move what is due and what arrives within ``timeout_s``; True when ``control_fd`` is readable."""
        now = time.monotonic()
        if self._held:
            timeout_s = max(0.0, min(timeout_s, self._held[0][0] - now))
        watch = [*self.fds, *([control_fd] if control_fd is not None else [])]
        readable, _, _ = select.select(watch, [], [], timeout_s)
        now = time.monotonic()
        for i, fd in enumerate(self.fds):
            if fd in readable:
                self._receive(fd, self.fds[1 - i], self.dirs[i], now)
        self._release(time.monotonic())
        return control_fd is not None and control_fd in readable

    def _receive(self, src: int, dst: int, direction: Direction, now: float) -> None:
        for _ in range(256):  # drain what is queued, without starving the other direction
            try:
                packet = os.read(src, MAX_PACKET_BYTES)
            except BlockingIOError:
                return
            for t in direction.admit(now, len(packet)):
                heapq.heappush(self._held, (t, next(self._order), dst, packet))

    def _release(self, now: float) -> None:
        while self._held and self._held[0][0] <= now:
            _, _, dst, packet = heapq.heappop(self._held)
            try:
                os.write(dst, packet)
            except OSError:  # the device is down (a cut end) or its queue is full: lost, as on a wire
                self.write_errors += 1

    def stats(self) -> dict:
        return {
            "a_to_b": msgspec.to_builtins(self.dirs[0].stats),
            "b_to_a": msgspec.to_builtins(self.dirs[1].stats),
            "in_flight": len(self._held),
            "write_errors": self.write_errors,
        }


def _answer(relay: Relay, line: str) -> dict:
    try:
        request = json.loads(line)
        if not isinstance(request, dict):
            raise ValueError("a request is a JSON object")
        if request.get("stats"):
            return relay.stats()
        unknown = set(request) - {"a_to_b", "b_to_a"}
        if unknown:
            raise ValueError(f"unknown keys {sorted(unknown)}: give a_to_b, b_to_a or stats")
        new = {k: msgspec.convert(v, Impairment) for k, v in request.items()}
    except (ValueError, msgspec.ValidationError) as exc:
        return {"error": str(exc)}
    for i, k in enumerate(("a_to_b", "b_to_a")):
        if k in new:
            relay.dirs[i].set(new[k])
    return {"ok": True}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--name", required=True, help="device name stem, e.g. igbt7-1 (devices STEM-a, STEM-b)")
    p.add_argument("--a-ns", required=True)
    p.add_argument("--a-addr", required=True)
    p.add_argument("--b-ns", required=True)
    p.add_argument("--b-addr", required=True)
    p.add_argument("--mtu", type=int, default=1500)
    p.add_argument("--seed", type=int, default=None, help="seed the random draws (a repeatable run)")
    a = p.parse_args(argv)
    dev_a, dev_b = f"{a.name}a"[:15], f"{a.name}b"[:15]
    fd_a, fd_b = open_tun(dev_a), open_tun(dev_b)
    place(dev_a, a.a_ns, a.a_addr, a.b_addr, a.mtu)
    place(dev_b, a.b_ns, a.b_addr, a.a_addr, a.mtu)
    rng = random.Random(a.seed)
    relay = Relay(fd_a, fd_b, Direction(rng=rng), Direction(rng=rng))
    out = sys.stdout
    out.write(json.dumps({"ready": True, "a": dev_a, "b": dev_b}) + "\n")
    out.flush()
    control = sys.stdin.fileno()
    os.set_blocking(control, False)
    pending = b""
    while True:
        if not relay.step(0.05, control):
            continue
        try:
            chunk = os.read(control, 65536)
        except BlockingIOError:
            continue
        if not chunk:
            return 0  # the owner closed our stdin (or died): the devices go with this process
        pending += chunk
        while b"\n" in pending:
            line, pending = pending.split(b"\n", 1)
            if line.strip():
                out.write(json.dumps(_answer(relay, line.decode(errors="replace"))) + "\n")
                out.flush()


if __name__ == "__main__":
    raise SystemExit(main())
