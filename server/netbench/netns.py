"""Network namespaces and veth links for multi-host tests, always torn down.

A :class:`Topology` creates namespaces named ``igbt-<pid>-<n>-<role>`` (unique per
test process and per topology) and veth pairs created directly *inside* them
(``ip -n A link add x type veth peer name y netns B``), so the host's own
network namespace never sees an interface, an address or a route of ours.
Addresses come from ``10.213.<k>.0/30`` subnets and live only inside our
namespaces. Leaving the ``with`` block (also on failure or Ctrl+C) kills the
processes still running inside our namespaces, then deletes the namespaces,
which deletes their veth ends and iptables rules with them.

Impairments (this kernel has no ``tc netem``): :meth:`Topology.impaired_link` joins two
namespaces through TUN devices and a relay process (server/netbench/tun_link.py) with delay,
jitter, loss, duplication, reordering and a bandwidth cap per direction, set at any time. On a
plain veth link: packet loss with ``iptables -m statistic --mode random`` on its INPUT
(:meth:`Topology.set_loss`) and a cut with ``ip link set DEV down`` (:meth:`Topology.cut`).

Needs root, ``ip`` (iproute2) and, for loss, ``iptables``; :func:`unavailable`
says why a test must skip.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence

import msgspec

from server.netbench.impairment import CLEAN, Impairment

_counter = itertools.count()


def _run(argv: Sequence[str], check: bool = True, timeout_s: float = 10.0) -> subprocess.CompletedProcess:
    proc = subprocess.run(list(argv), capture_output=True, text=True, timeout=timeout_s)
    if check and proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({proc.returncode}): {proc.stderr.strip()}")
    return proc


def unavailable(need_iptables: bool = True) -> str:
    """Why namespace tests cannot run here ('' when they can)."""
    if os.geteuid() != 0:
        return "network namespace tests need root (ip netns add)"
    if shutil.which("ip") is None:
        return "iproute2's `ip` is not installed (apt-get install -y iproute2)"
    if need_iptables and shutil.which("iptables") is None:
        return "iptables is not installed (apt-get install -y iptables); it injects the packet loss"
    name = f"igbt-{os.getpid()}-probe{next(_counter)}"
    try:
        made = _run(["ip", "netns", "add", name], check=False)
        if made.returncode != 0:
            return f"`ip netns add` does not work here: {made.stderr.strip()}"
        if need_iptables:
            ipt = _run(["ip", "netns", "exec", name, "iptables", "-L", "INPUT", "-n"], check=False)
            if ipt.returncode != 0:
                return f"iptables does not work inside a namespace: {ipt.stderr.strip()}"
    finally:
        _run(["ip", "netns", "del", name], check=False)
    return ""


def sweep_stale() -> list[str]:
    """Delete ``igbt-<pid>-*`` namespaces left by test processes that no longer exist."""
    gone = []
    out = _run(["ip", "netns", "list"], check=False).stdout
    for line in out.splitlines():
        name = line.split()[0] if line.split() else ""
        parts = name.split("-")
        if len(parts) < 3 or parts[0] != "igbt" or not parts[1].isdigit():
            continue
        pid = int(parts[1])
        if pid == os.getpid() or os.path.exists(f"/proc/{pid}"):
            continue
        _kill_pids_in(name)
        _run(["ip", "netns", "del", name], check=False)
        gone.append(name)
    return gone


def _kill_pids_in(ns: str) -> None:
    pids = _run(["ip", "netns", "pids", ns], check=False).stdout.split()
    for sig in (signal.SIGTERM, signal.SIGKILL):
        alive = []
        for p in pids:
            try:
                os.kill(int(p), sig)
                alive.append(p)
            except (ProcessLookupError, ValueError):
                pass
        if not alive:
            return
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and any(os.path.exists(f"/proc/{p}") for p in alive):
            time.sleep(0.05)
        pids = [p for p in alive if os.path.exists(f"/proc/{p}")]


class Link:
    """One veth pair between two namespaces, a /30 with ``a_addr`` and ``b_addr``."""

    def __init__(self, a_ns: str, a_dev: str, a_addr: str, b_ns: str, b_dev: str, b_addr: str) -> None:
        self.a_ns, self.a_dev, self.a_addr = a_ns, a_dev, a_addr
        self.b_ns, self.b_dev, self.b_addr = b_ns, b_dev, b_addr

    def ends(self) -> tuple[tuple[str, str], tuple[str, str]]:
        return (self.a_ns, self.a_dev), (self.b_ns, self.b_dev)


class ImpairedLink:
    """A link through server/netbench/tun_link.py: ``a_addr`` in namespace A, ``b_addr`` in B.

    :meth:`set` changes what each direction does; :meth:`stats` counts packets by fate. The link
    (both devices) ends with :meth:`close` or with the process that made it.
    """

    def __init__(self, proc: subprocess.Popen, a_ns: str, a_dev: str, a_addr: str, b_ns: str, b_dev: str, b_addr: str):
        self.proc = proc
        self.a_ns, self.a_dev, self.a_addr = a_ns, a_dev, a_addr
        self.b_ns, self.b_dev, self.b_addr = b_ns, b_dev, b_addr

    def ends(self) -> tuple[tuple[str, str], tuple[str, str]]:
        return (self.a_ns, self.a_dev), (self.b_ns, self.b_dev)

    def _ask(self, request: dict) -> dict:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps(request) + "\n")
        self.proc.stdin.flush()
        answer = json.loads(self.proc.stdout.readline() or "{}")
        if "error" in answer:
            raise ValueError(f"the impaired link refused {request}: {answer['error']}")
        return answer

    def set(self, a_to_b: Impairment | None = None, b_to_a: Impairment | None = None) -> None:
        """New impairments for either direction (None: leave it as it is)."""
        request = {k: msgspec.to_builtins(v) for k, v in (("a_to_b", a_to_b), ("b_to_a", b_to_a)) if v is not None}
        if request:
            self._ask(request)

    def both(self, impairment: Impairment) -> None:
        """The same impairment in both directions."""
        self.set(impairment, impairment)

    def stats(self) -> dict:
        return self._ask({"stats": True})

    def close(self) -> None:
        if self.proc.poll() is None:
            assert self.proc.stdin is not None
            self.proc.stdin.close()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)


class Topology:
    """Namespaces by role and veth links between them; a context manager that always cleans up.

    >>> with Topology(["c", "l"]) as t:
    ...     link = t.link("c", "l")                    # 10.213.1.1 in c <-> 10.213.1.2 in l
    ...     t.exec_argv("l", ["ping", "-c1", link.a_addr])
    """

    def __init__(self, roles: Sequence[str]) -> None:
        self.prefix = f"igbt-{os.getpid()}-{next(_counter)}"
        self.roles = list(roles)
        self.ns: dict[str, str] = {r: f"{self.prefix}-{r}" for r in roles}
        self.links: dict[tuple[str, str], Link] = {}
        self._made: list[str] = []
        self._subnet = itertools.count(1)
        self.impaired: dict[tuple[str, str], ImpairedLink] = {}

    # -- lifecycle --------------------------------------------------------------------
    def __enter__(self) -> Topology:
        try:
            for name in self.ns.values():
                _run(["ip", "netns", "add", name])
                self._made.append(name)
                _run(["ip", "-n", name, "link", "set", "lo", "up"])
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Kill what still runs in our namespaces, delete them (and their veths and rules); idempotent."""
        for lk in self.impaired.values():
            lk.close()
        self.impaired.clear()
        for name in reversed(self._made):
            _kill_pids_in(name)
        for name in reversed(self._made):
            _run(["ip", "netns", "del", name], check=False)
        self._made.clear()

    # -- building -----------------------------------------------------------------------
    def link(self, a: str, b: str) -> Link:
        """A veth pair between roles ``a`` and ``b``, up, with a fresh 10.213.k.0/30."""
        k = next(self._subnet)
        if k > 255:
            raise RuntimeError("more than 255 links in one topology")
        a_dev, b_dev = f"to-{b}"[:15], f"to-{a}"[:15]
        a_ns, b_ns = self.ns[a], self.ns[b]
        a_addr, b_addr = f"10.213.{k}.1", f"10.213.{k}.2"
        _run(["ip", "-n", a_ns, "link", "add", a_dev, "type", "veth", "peer", "name", b_dev, "netns", b_ns])
        for ns, dev, addr in ((a_ns, a_dev, a_addr), (b_ns, b_dev, b_addr)):
            _run(["ip", "-n", ns, "addr", "add", f"{addr}/30", "dev", dev])
            _run(["ip", "-n", ns, "link", "set", dev, "up"])
        lk = Link(a_ns, a_dev, a_addr, b_ns, b_dev, b_addr)
        self.links[(a, b)] = lk
        return lk

    def impaired_link(self, a: str, b: str, seed: int | None = None, start: Impairment = CLEAN) -> ImpairedLink:
        """Roles ``a`` and ``b`` joined through TUN devices and a relay that impairs each direction."""
        k = next(self._subnet)
        if k > 255:
            raise RuntimeError("more than 255 links in one topology")
        a_addr, b_addr = f"10.213.{k}.1", f"10.213.{k}.2"
        stem = f"ig{os.getpid() % 100000}-{k}"
        argv = [sys.executable, "-m", "server.netbench.tun_link", "--name", stem]
        argv += ["--a-ns", self.ns[a], "--a-addr", a_addr, "--b-ns", self.ns[b], "--b-addr", b_addr]
        if seed is not None:
            argv += ["--seed", str(seed)]
        proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert proc.stdout is not None
        ready = json.loads(proc.stdout.readline() or "{}")
        if not ready.get("ready"):
            err = proc.stderr.read() if proc.stderr and proc.poll() is not None else ""
            proc.kill()
            raise RuntimeError(f"the impaired link {a}-{b} did not start: {err.strip() or ready}")
        lk = ImpairedLink(proc, self.ns[a], ready["a"], a_addr, self.ns[b], ready["b"], b_addr)
        self.impaired[(a, b)] = lk
        lk.set(start, start)
        return lk

    def exec_argv(self, role: str, argv: Sequence[str]) -> list[str]:
        """``argv`` run inside the namespace of ``role``."""
        return ["ip", "netns", "exec", self.ns[role], *argv]

    def run(self, role: str, argv: Sequence[str], check: bool = True) -> subprocess.CompletedProcess:
        return _run(self.exec_argv(role, argv), check=check)

    # -- impairments -----------------------------------------------------------------------
    def set_loss(self, a: str, b: str, probability: float) -> None:
        """Drop ``probability`` of the packets arriving at each end of link a-b (iptables statistic)."""
        lk = self.links[(a, b)]
        for ns, dev in lk.ends():
            chain = ["ip", "netns", "exec", ns, "iptables"]
            _run([*chain, "-F", "INPUT"])
            if probability > 0:
                _run(
                    [
                        *chain,
                        "-A",
                        "INPUT",
                        "-i",
                        dev,
                        "-m",
                        "statistic",
                        "--mode",
                        "random",
                        "--probability",
                        f"{probability:.4f}",
                        "-j",
                        "DROP",
                    ]
                )

    def dropped(self, a: str, b: str) -> int:
        """Packets dropped so far by the loss rules of link a-b (both ends)."""
        total = 0
        for ns, _dev in self.links[(a, b)].ends():
            out = _run(["ip", "netns", "exec", ns, "iptables", "-L", "INPUT", "-n", "-v", "-x"], check=False).stdout
            for line in out.splitlines():
                f = line.split()
                if len(f) > 2 and f[2] == "DROP" and f[0].isdigit():
                    total += int(f[0])
        return total

    def set_rto_min(self, a: str, b: str, rto_min_ms: int) -> None:
        """Lower TCP's minimum retransmission timeout (Linux default 200 ms) on link a-b's routes."""
        lk = self.links[(a, b)]
        for ns, dev, addr in ((lk.a_ns, lk.a_dev, lk.a_addr), (lk.b_ns, lk.b_dev, lk.b_addr)):
            net = addr.rsplit(".", 1)[0] + ".0/30"
            _run(
                [
                    "ip",
                    "-n",
                    ns,
                    "route",
                    "change",
                    net,
                    "dev",
                    dev,
                    "proto",
                    "kernel",
                    "scope",
                    "link",
                    "src",
                    addr,
                    "rto_min",
                    f"{rto_min_ms}ms",
                ]
            )

    def cut(self, a: str, b: str, up: bool = False) -> None:
        """Unplug link a-b at ``b``'s end (``ip link set DEV down``; the peer loses its carrier), or plug it back."""
        lk = self.links[(a, b)]
        _run(["ip", "-n", lk.b_ns, "link", "set", lk.b_dev, "up" if up else "down"])
