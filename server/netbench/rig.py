"""A whole rig across three network namespaces, over impaired links (``igbt netbench``, tests).

Topology (server/netbench/netns.py builds it; 10.213.k.0/30 addresses inside the namespaces only):

    ns L: leader agent   --tcp+udp 10.213.1.2 -> 10.213.1.1--+  impaired link (tun_link.py)
                                                            ns C: router :7447 + coordinator (loopback)
    ns F: follower agent --tcp+udp 10.213.2.2 -> 10.213.2.1--+  impaired link (tun_link.py)

Each arm's link is a pair of TUN devices joined by server/netbench/tun_link.py, which delays,
jitters, drops, duplicates, reorders and rate-caps each direction's packets
(:meth:`NetnsRig.impair`, :meth:`NetnsRig.cut`). The agents connect to the router over both TCP
and UDP (agents/zenoh_session.py's ``sample_link``, "auto" on a non-loopback address), so states
and commands travel best effort and everything else reliably, as across real machines.

The emulated buses ("the hardware", ``igbt emulate``) run in the host namespace; their ptys are
files, reachable from every namespace. Their Zenoh side channel (operator input, ground truth)
and the observer reach the router over a Unix socket (also a file), so the ground truth is never
impaired. Each agent also listens on its own namespace's loopback, where a probe
(server/netbench/probe.py) records the arm's own states: that view survives a cut link.

The coordinator is a Zenoh *client* of the router. The agents are peers (so that the probes can
attach to them) that listen on loopback only, with gossip off, so nothing bypasses the router
and the impaired links.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np

from agents import messages as wire
from agents.config import load_rig
from server.launcher import wait_for
from server.netbench.impairment import CLEAN, Impairment
from server.netbench.netns import ImpairedLink, Topology
from server.observer import Observer, pairs_engaged

ROUTER_PORT = 7447


class RigTransport(msgspec.Struct, frozen=True):
    """How the agents reach the router across the impaired links."""

    label: str
    sample_link: str
    """agents/zenoh_session.py's ``sample_link`` of every process."""
    proto: str
    """The agents' connect endpoint's protocol (the router listens on it)."""
    options: tuple[str, ...] = ()
    """Zenoh config overrides of every process."""


TRANSPORTS: dict[str, RigTransport] = {
    "auto": RigTransport("TCP + UDP samples", "auto", "tcp"),
    "off": RigTransport("TCP only", "off", "tcp"),
    "udp": RigTransport("UDP only", "off", "udp"),
}
"""The transports ``igbt netbench`` compares, by name; "auto" is the shipped default."""
AGENT_PORT = {"leader": 7451, "follower": 7450}
NO_BYPASS = ("scouting/gossip/enabled:false",)
EMULATED_BUS_TOLERANCE = (
    "error_budget = { retries_per_tick = 20, max_errors_in_window = 2000 }\n"
    "probe_other_baud_rates = false\nping_retries = 5"
)
"""Added to every bus of the rig: the emulated buses share the cores with everything else, so a
wider bus error budget keeps a starved emulator from faulting an agent (what is measured is the
network), and no baud-rate probing (a late answer to a 4 Mbps ping was once taken for a 9600 bps
motor)."""


class Proc:
    """A child process with a stdin pipe (closing it stops a probe) and captured output."""

    def __init__(self, name: str, argv: list[str], ready: str, timeout_s: float = 30.0) -> None:
        self.name, self.argv = name, argv
        self.lines: list[str] = []
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            argv,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            start_new_session=True,
        )
        up = threading.Event()
        stdout = self.proc.stdout
        assert stdout is not None  # stdout=PIPE

        def read() -> None:
            for line in stdout:
                self.lines.append(line.rstrip("\n"))
                del self.lines[:-400]
                if ready in line:
                    up.set()
            up.set()

        threading.Thread(target=read, daemon=True).start()
        if not up.wait(timeout_s) or self.proc.poll() is not None:
            tail = "\n".join(self.lines[-15:])
            self.stop()
            raise RuntimeError(f"{name} did not start ({' '.join(argv)}):\n{tail}")

    def send(self, text: str) -> None:
        assert self.proc.stdin is not None  # stdin=PIPE
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def stop(self, timeout_s: float = 8.0) -> int | None:
        try:
            if self.proc.stdin is not None:  # stdin=PIPE: always
                self.proc.stdin.close()
        except OSError:
            pass
        for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            if self.proc.poll() is not None:
                break
            try:
                self.proc.send_signal(sig)
                self.proc.wait(wait)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                continue
        return self.proc.poll()


def rig_variant(src: Path, dst: Path, settings: dict[str, str] | None = None, bus_extra: str = "") -> Path:
    """A copy of a rig config with absolute URDF paths, every ``key = ...`` line of ``settings``
    set to its TOML value, and ``bus_extra`` added to every ``[arms.*.bus]`` table."""
    src = src.resolve()
    text = src.read_text().replace('urdf = "urdf/', f'urdf = "{src.parent}/urdf/')
    for key, value in (settings or {}).items():
        text, n = re.subn(rf"^{re.escape(key)}\s*=.*$", f"{key} = {value}", text, flags=re.M)
        if n == 0:
            raise ValueError(f"{src} has no `{key} = ...` line to change")
    if bus_extra:
        if "error_budget" in bus_extra:  # the config's own budget gives way to the test's
            text = re.sub(r"^error_budget\s*=.*$\n?", "", text, flags=re.M)
        text = re.sub(r"^(\[arms\.[^\]]+\.bus\])$", lambda m: f"{m.group(1)}\n{bus_extra}", text, flags=re.M)
    dst.write_text(text)
    return dst


class NetnsRig:
    """Start with ``with NetnsRig(config) as rig``; everything stops and the namespaces go on exit."""

    def __init__(
        self,
        config: Path,
        zenoh_options: tuple[str, ...] = (),
        transport: str = "auto",
        nice: int = 0,
        seed: int | None = None,
    ) -> None:
        """``transport``: a key of :data:`TRANSPORTS` ("auto" = a UDP link for the samples beside
        TCP, as shipped; "off" = TCP only; "udp" = Zenoh's UDP link only).
        ``nice``: run every child at this niceness (negative: ahead of other jobs on a shared machine).
        ``seed``: seed the links' random draws."""
        self.nice = ["nice", "-n", str(nice)] if nice else []
        if transport not in TRANSPORTS:
            raise ValueError(f"transport {transport!r}: give one of {', '.join(TRANSPORTS)}")
        self.transport = TRANSPORTS[transport]
        self.sample_link = self.transport.sample_link
        self.seed = seed
        self.config = str(config)
        self.rig = load_rig(config)
        self.options = NO_BYPASS + self.transport.options + tuple(zenoh_options)
        self.tmp = tempfile.TemporaryDirectory(prefix="igbt-netns-")
        self.sock = f"unixsock-stream/{self.tmp.name}/router.sock"
        self.topo = Topology(["c", "l", "f"])
        self.links: dict[str, ImpairedLink] = {}
        self.procs: list[tuple[str, Proc]] = []
        self.probe_files: dict[str, str] = {}
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.worlds: dict[str, list[wire.SimWorldState]] = {a: [] for a in self.rig.arms}
        self.statuses: list[wire.CoordinatorStatus] = []
        self._observer: Observer | None = None
        self.operator: threading.Thread | None = None

    @property
    def observer(self) -> Observer:
        """The observer session over the router's Unix socket; there is one while the rig runs."""
        assert self._observer is not None, "the rig is not running"
        return self._observer

    # -- start ---------------------------------------------------------------------------
    def _python(self, role: str, name: str, kind: str, args: list[str], ready: str) -> Proc:
        p = Proc(name, self.nice + self.topo.exec_argv(role, [sys.executable, *args]), ready)
        self.procs.append((kind, p))
        return p

    def _opts(self) -> list[str]:
        return [*(x for o in self.options for x in ("-o", o)), "--sample-link", self.sample_link]

    def __enter__(self) -> NetnsRig:
        try:
            self.topo.__enter__()
            seeds = (None, None) if self.seed is None else (self.seed, self.seed + 1)
            links = self.links = {
                "leader": self.topo.impaired_link("c", "l", seed=seeds[0]),
                "follower": self.topo.impaired_link("c", "f", seed=seeds[1]),
            }
            role = {"leader": "l", "follower": "f"}
            proto = self.transport.proto
            listen = [f"{proto}/{lk.a_addr}:{ROUTER_PORT}" for lk in links.values()]
            listen += [f"tcp/127.0.0.1:{ROUTER_PORT}", self.sock]
            self._python(
                "c",
                "router",
                "router",
                [
                    "-m",
                    "server.cli",
                    "router",
                    *[x for e in listen for x in ("--listen", e)],
                    "--sample-link",
                    self.sample_link,
                    *(x for o in self.transport.options for x in ("-o", o)),
                ],
                "[router] Zenoh router listening",
            )
            self._python(
                "c",
                "coordinator",
                "coordinator",
                [
                    "-m",
                    "server.cli",
                    "coordinator",
                    "--config",
                    self.config,
                    "--connect",
                    f"tcp/127.0.0.1:{ROUTER_PORT}",
                    "-o",
                    'mode:"client"',
                    *self._opts(),
                ],
                "[coordinator] rig",
            )
            self._start_emulators()
            self._observer = obs = Observer(self.rig, self.sock)
            obs._subs.pop(0).undeclare()  # its state history: the probes record the states
            self._watch()
            for arm in ("follower", "leader"):
                self._python(
                    role[arm],
                    arm,
                    "agent",
                    [
                        "-m",
                        "server.cli",
                        "agent",
                        "--config",
                        self.config,
                        "--arm",
                        arm,
                        "--port",
                        f"{self.tmp.name}/{arm}.pty",
                        "--connect",
                        f"{proto}/{links[arm].a_addr}:{ROUTER_PORT}",
                        # a peer (not the default client) so that its namespace's probe can attach
                        "--listen",
                        f"tcp/127.0.0.1:{AGENT_PORT[arm]}",
                        "-o",
                        'mode:"peer"',
                        *self._opts(),
                    ],
                    "agent of rig",
                )
                out = self.probe_files[arm] = f"{self.tmp.name}/{arm}.jsonl"
                self._python(
                    role[arm],
                    f"probe-{arm}",
                    "probe",
                    [
                        "-m",
                        "server.netbench.probe",
                        "--connect",
                        f"tcp/127.0.0.1:{AGENT_PORT[arm]}",
                        "--key",
                        wire.key(self.rig.name, arm, "state"),
                        "--out",
                        out,
                    ],
                    "netns_probe ready",
                )
            assert wait_for(lambda: pairs_engaged(obs.status), 20), (
                f"the pair never engaged across namespaces: {obs.status}\n{self.tails()}"
            )
        except BaseException:
            self.__exit__()
            raise
        return self

    def _start_emulators(self) -> None:
        """``igbt emulate`` per arm in the host namespace (own processes: a starved bus would fault the agent)."""
        for arm in self.rig.arms:
            p = Proc(
                f"emulate-{arm}",
                [
                    *self.nice,
                    sys.executable,
                    "-m",
                    "server.cli",
                    "emulate",
                    "--config",
                    self.config,
                    "--arm",
                    arm,
                    "--link",
                    f"{self.tmp.name}/{arm}.pty",
                    "--connect",
                    self.sock,
                ],
                "igbt emulate:",
            )
            self.procs.append(("emulate", p))

    def _watch(self) -> None:
        dec_w, dec_c = wire.WireDecoder(wire.SimWorldState), wire.WireDecoder(wire.CoordinatorStatus)

        def on_world(s):
            m = dec_w.try_decode(s.payload.to_bytes())
            if m is not None:
                self.worlds[m.arm].append(m)

        def on_status(s):
            m = dec_c.try_decode(s.payload.to_bytes())
            if m is not None:
                self.statuses.append(m)

        ses, name = self.observer.session, self.rig.name
        self.observer._subs += [
            ses.declare_subscriber(wire.key(name, "*", "sim", "world"), on_world),
            ses.declare_subscriber(wire.key(name, "coordinator", "status"), on_status),
        ]

    def tails(self, n: int = 4) -> str:
        """The last lines of every child process, for failure messages."""
        return "\n".join(f"{p.name} (exit {p.proc.poll()}): " + " | ".join(p.lines[-n:]) for _, p in self.procs)

    # -- the virtual operator ------------------------------------------------------------------
    def start_operator(
        self,
        amplitude_rad: float = 0.3,
        freq_hz: float = 0.5,
        k_n_m_per_rad: float = 0.15,
        damping_n_m_s: float = 0.0,
        rate_hz: float = 100.0,
    ) -> None:
        """A hand on the leader: a soft spring pulling it along a sine (through the sim side channel).

        Soft, because the hand sees the leader through 50 Hz ground truth over Zenoh: a stiff
        spring with that delay would shake the leader by itself.
        """
        t0 = time.monotonic()

        def loop() -> None:
            while not self._stop.wait(1.0 / rate_hz):
                w = self.observer.worlds.get("leader")
                if w is None:
                    continue
                target = amplitude_rad * np.sin(2 * np.pi * freq_hz * (time.monotonic() - t0))
                tau = k_n_m_per_rad * (target - w.q_rad[0]) - damping_n_m_s * w.dq_rad_s[0]
                self.observer.push("leader", [float(np.clip(tau, -0.1, 0.1))])

        self.operator = threading.Thread(target=loop, daemon=True)
        self.operator.start()

    # -- impairments -----------------------------------------------------------------------------
    def impair(self, impairment: Impairment = CLEAN, arms: tuple[str, ...] = ("leader", "follower")) -> None:
        """The same impairment on both directions of the links of ``arms`` (both: every message
        crosses two impaired links, e.g. follower -> router -> leader)."""
        for arm in arms:
            self.links[arm].both(impairment)

    def cut(self, arm: str, down: bool = True) -> None:
        """Pull ``arm``'s cable (every packet of its link dropped, both ways), or plug it back."""
        self.links[arm].both(Impairment(cut=True) if down else CLEAN)

    def dropped(self) -> int:
        """Packets the links dropped so far (lost, cut or over a full queue), both links, both ways."""
        total = 0
        for lk in self.links.values():
            st = lk.stats()
            total += sum(st[d][k] for d in ("a_to_b", "b_to_a") for k in ("lost", "cut", "queue_full"))
        return total

    def probe(self, arm: str) -> list[list]:
        with open(self.probe_files[arm]) as f:
            rows = []
            for line in f:
                try:
                    rows.append(json.loads(line))
                except ValueError:  # a line still being written
                    pass
            return rows

    # -- stop ---------------------------------------------------------------------------------------
    def __exit__(self, *exc) -> None:
        self._stop.set()
        for kind in ("agent", "probe", "coordinator", "emulate", "router"):
            group = [p for k, p in self.procs if k == kind]
            for p in group:
                if p.proc.poll() is None:
                    p.proc.send_signal(signal.SIGINT)
            for p in group:
                p.stop()
        if self._observer is not None:
            self._observer.close()
        for t in self._threads:
            t.join(10)
        self.topo.close()
        self.tmp.cleanup()


# -- measuring a window ---------------------------------------------------------------------------
def episodes(rows: list[list], t0_ns: int, t1_ns: int) -> list[tuple[int, int, str]]:
    """(start_ns, end_ns, reason) of each hold in the window, from probe rows."""
    out, start, reason = [], None, ""
    for r in rows:
        if not t0_ns <= r[0] <= t1_ns:
            continue
        if r[2] and start is None:
            start, reason = r[0], r[3]
        elif not r[2] and start is not None:
            out.append((start, r[0], reason))
            start = None
    if start is not None:
        out.append((start, t1_ns, reason))
    return out


def kind(reason: str) -> str:
    """A hold reason without its figures: 'deadman', 'late commands', 'coordinator', 'ramp', ..."""
    if reason.startswith("commands arrive"):
        return "late commands"
    if "coordinator" in reason:
        return "coordinator"
    if reason.startswith("ramping"):
        return "ramp"
    return reason.split(":")[0]


def measure(rig: NetnsRig, seconds: float) -> dict:
    """Follow error (ground truth), holds, latency and gate-offs over the next ``seconds``."""
    d0 = rig.dropped()
    t0 = time.time_ns()
    time.sleep(seconds)
    t1 = time.time_ns()
    time.sleep(0.3)  # let the probes flush
    w_l = [w for w in list(rig.worlds["leader"]) if t0 <= w.stamp_ns <= t1]
    w_f = [w for w in list(rig.worlds["follower"]) if t0 <= w.stamp_ns <= t1]
    tl = np.array([w.stamp_ns for w in w_l]) / 1e9
    ql = np.array([w.q_rad[0] for w in w_l])
    tf = np.array([w.stamp_ns for w in w_f]) / 1e9
    qf = np.array([w.q_rad[0] for w in w_f])
    lags = np.arange(0, 0.4, 0.002)
    if len(tl) and len(tf):
        err = qf - np.interp(tf, tl, ql)
        rms_at = [np.sqrt(np.mean((qf - np.interp(tf - s, tl, ql)) ** 2)) for s in lags]
    else:  # no ground truth in the window (an emulator starved or gone): say so with NaNs
        err, rms_at = np.array([np.nan]), [np.nan] * len(lags)
        tf, qf = np.zeros(0), np.zeros(0)
    motion = float(np.std(ql)) if len(ql) else 0.0
    best = float(lags[int(np.argmin(rms_at))])
    corr = float(np.corrcoef(qf, np.interp(tf - best, tl, ql))[0, 1]) if len(qf) > 2 else 0.0
    speed = np.array([w.dq_rad_s[0] for w in w_l]) if w_l else np.zeros(1)
    lead, foll = rig.probe("leader"), rig.probe("follower")
    # Correlation while the follower was engaged (its own agent said: not holding).
    pt = np.array([r[0] for r in foll], dtype=np.int64) / 1e9
    ph = np.array([bool(r[2]) for r in foll])
    engaged_corr = float("nan")
    if len(pt) and len(qf) > 2:
        idx = np.clip(np.searchsorted(pt, tf), 0, len(pt) - 1)
        m = ~ph[idx]
        if m.sum() > 20:
            engaged_corr = float(np.corrcoef(qf[m], np.interp(tf[m] - best, tl, ql))[0, 1])
    seen: set[int] = set()
    lat_ms: list[float] = []
    for r in lead:
        if t0 <= r[0] <= t1 and r[4] >= 0 and r[4] not in seen and r[5] > 0 and not r[2]:
            seen.add(r[4])
            lat_ms.append(r[5] / 1e6)
    lat = np.array(lat_ms) if lat_ms else np.array([np.nan])
    f_holds, l_holds = episodes(foll, t0, t1), episodes(lead, t0, t1)
    st = [s for s in list(rig.statuses) if t0 <= s.stamp_ns <= t1]
    gated = sum(1 for a, b in itertools.pairwise(st) if b.pairs[0].gated_off and not a.pairs[0].gated_off)
    return {
        "window_s": seconds,
        "follow_rms_rad": float(np.sqrt(np.mean(err**2))),
        "follow_max_rad": float(np.max(np.abs(err))),
        "lag_ms": float(lags[int(np.argmin(rms_at))] * 1e3),
        "rms_after_lag_rad": float(np.min(rms_at)),
        "leader_motion_rms_rad": motion,
        "follower_motion_rms_rad": float(np.std(qf)) if len(qf) else 0.0,
        "correlation": corr,
        "engaged_correlation": engaged_corr,
        "tracking_ratio": float(np.min(rms_at)) / motion if motion > 0 else float("inf"),
        "leader_speed_rms_rad_s": float(np.sqrt(np.mean(speed**2))),
        "follower_holds": len(f_holds),
        "follower_held_ms": sum((b - a) for a, b, _ in f_holds) / 1e6,
        "follower_hold_reasons": dict(Counter(kind(r) for _, _, r in f_holds)),
        "follower_longest_hold_ms": max(((b - a) / 1e6 for a, b, _ in f_holds), default=0.0),
        "leader_holds": len(l_holds),
        "leader_held_ms": sum((b - a) for a, b, _ in l_holds) / 1e6,
        "gate_offs": gated,
        "gated_off_fraction": (sum(s.pairs[0].gated_off for s in st) / len(st)) if st else float("nan"),
        "latency_p50_ms": float(np.nanpercentile(lat, 50)),
        "latency_p99_ms": float(np.nanpercentile(lat, 99)),
        "latency_samples": int(np.sum(~np.isnan(lat))),
        "dropped_packets": rig.dropped() - d0,
        "follower_states": sum(1 for r in foll if t0 <= r[0] <= t1),
    }


def first_after(rows: list[list], t_ns: int, pred) -> int | None:
    return next((r[0] for r in rows if r[0] > t_ns and pred(r)), None)


def cut_follower_link(rig: NetnsRig, down_s: float = 1.0) -> dict:
    """Unplug the follower's link for ``down_s``; when the deadman, the gate-off and the leader's hold came."""
    t_cut = time.time_ns()
    rig.cut("follower")
    try:
        wait_for(lambda: first_after(rig.probe("follower"), t_cut, lambda r: r[2] and "deadman" in r[3]) is not None, 5)
        time.sleep(max(0.0, down_s - (time.time_ns() - t_cut) / 1e9))
    finally:
        rig.cut("follower", down=False)
    t_up = time.time_ns()
    recovered = wait_for(lambda: first_after(rig.probe("follower"), t_up, lambda r: not r[2]) is not None, 20)
    time.sleep(0.3)
    foll, lead = rig.probe("follower"), rig.probe("leader")
    t_dead = first_after(foll, t_cut, lambda r: r[2] and "deadman" in r[3])
    t_hold = first_after(foll, t_cut, lambda r: r[2])
    t_lead = first_after(lead, t_cut, lambda r: r[2] and r[7] == 0.0)
    gated = [s for s in list(rig.statuses) if s.stamp_ns > t_cut and s.pairs[0].gated_off]
    t_back = first_after(foll, t_up, lambda r: not r[2])
    ms = lambda t, ref=t_cut: (t - ref) / 1e6 if t is not None else None  # noqa: E731
    return {
        "down_s": down_s,
        "follower_hold_ms": ms(t_hold),
        "follower_first_reason": next((r[3] for r in foll if r[0] == t_hold), ""),
        "deadman_trip_ms": ms(t_dead),
        "deadman_reason": next((r[3] for r in foll if r[0] == t_dead), ""),
        "coordinator_gate_off_ms": ms(gated[0].stamp_ns) if gated else None,
        "coordinator_reason": gated[0].pairs[0].reason if gated else "",
        "leader_gate_closed_ms": ms(t_lead),
        "leader_reason": next((r[3] for r in lead if r[0] == t_lead), ""),
        "follower_held_through_cut": all(r[2] for r in foll if t_hold is not None and t_hold <= r[0] <= t_up),
        "recovered": recovered,
        "recovered_after_replug_ms": ms(t_back, t_up),
    }
