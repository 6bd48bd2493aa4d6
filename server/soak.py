"""Soak an emulated rig: run it for minutes at its top rate with faults injected at random.

A benchmark, not a test. Brings up the whole rig (router, coordinator, one `igbt emulate`
and one `igbt agent` per arm, real processes over loopback Zenoh, as `igbt bench` does),
drives each leader with a slow scripted operator (a sinusoidal push through
``sim/operator``) and, every ``--fault-every-s`` seconds on average, injects a fault
through ``igbt/<rig>/<arm>/sim/fault`` that the agents' error budget must ride through:
a few dropped or corrupted status packets, or (rarely) a freeze of one ID for a few
milliseconds. Every ``--sample-every-s`` seconds it samples each process's RSS
(VmRSS) and CPU, each agent's tick rate, the leader latency, bus errors, holds,
latched faults, rejected messages, and whether any process died. At the end it prints a
table per minute and a verdict (no crash, memory growth per process as the slope of a
linear fit in MB/min, latency drift first vs last five minutes).

Examples:
  igbt soak --minutes 30 --json soak.json
  igbt soak --seconds 20 --fault-every-s 1
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import random
import re
import threading
import time
from collections import Counter
from pathlib import Path

import msgspec

from agents import cli_types, rig_clock
from agents import messages as wire
from agents.config import RigConfig, load_rig, shipped_config
from agents.signals import install_stop_handlers, restore_handlers
from server.bench import _cpu_s, with_rate
from server.experiments.harness import RigHarness
from server.launcher import set_priority
from server.soak_stats import ArmWindow, Sample, format_verdict, minute_table, percentile, verdict

logger = logging.getLogger(__name__)


_DIGITS = re.compile(r"\d+")


class SoakConfig(msgspec.Struct, frozen=True, kw_only=True):
    rig: str = "xm430_pair"
    config: str | None = None
    seconds: float = 1800.0
    rate_hz: float | None = None
    """Loop rate of every arm (None: the config's)."""
    fault_every_s: float = 5.0
    """Mean time between injected faults (0: none)."""
    freeze_ms: float = 20.0
    """Length of a freeze of one ID, timed by the emulator: well inside the deadman (50 ms) and the
    error budget (6 attempts of ~35 ms each in one tick)."""
    sample_every_s: float = 10.0
    push_n_m: float = 0.05
    """Amplitude of the scripted operator's push on each leader's first joint."""
    push_period_s: float = 8.0
    seed: int = 0
    json_path: str | None = None


def rss_mb(pid: int) -> float:
    """VmRSS of ``pid`` in MB (NaN once it has exited)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


class Monitor:
    """Accumulates states and statuses between samples (the harness's Recorder keeps only the latest)."""

    def __init__(self, h: RigHarness) -> None:
        self.rig = h.rig
        self._lock = threading.Lock()
        self._dec = wire.WireDecoder(wire.ArmState)
        self._win: dict[str, list[wire.ArmState]] = {a: [] for a in self.rig.arms}
        self.status: wire.CoordinatorStatus | None = None
        self.gated_off = 0
        self.fault_texts: set[str] = set()
        session = h.recorder.session
        self._subs = [
            session.declare_subscriber(wire.key(self.rig.name, "*", "state"), self._on_state),
            session.declare_subscriber(wire.key(self.rig.name, "coordinator", "status"), self._on_status),
        ]
        self._cdec = wire.WireDecoder(wire.CoordinatorStatus)

    def _on_state(self, sample) -> None:
        m = self._dec.try_decode(sample.payload.to_bytes())
        if m is not None and m.arm in self._win:
            with self._lock:
                self._win[m.arm].append(m)

    def _on_status(self, sample) -> None:
        m = self._cdec.try_decode(sample.payload.to_bytes())
        if m is not None:
            with self._lock:
                self.status = m
                self.gated_off += any(p.gated_off for p in m.pairs)

    def take(self) -> tuple[dict[str, list[wire.ArmState]], int]:
        with self._lock:
            win, self._win = self._win, {a: [] for a in self.rig.arms}
            gated, self.gated_off = self.gated_off, 0
        return win, gated

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


class FaultInjector:
    """Random faults within the error budget, through the emulators' ``sim/fault`` key."""

    def __init__(self, h: RigHarness, config: SoakConfig, rng: random.Random) -> None:
        self.h, self.config, self.rng = h, config, rng
        self.counts = {"drop": 0, "corrupt": 0, "freeze": 0}
        self._seq = 0
        self._pubs = {
            a: h.recorder.session.declare_publisher(wire.key(h.rig.name, a, "sim", "fault")) for a in h.rig.arms
        }
        self.next_t = self._draw(time.monotonic())

    def _draw(self, now: float) -> float:
        every = self.config.fault_every_s
        return math.inf if every <= 0 else now + self.rng.uniform(0.5, 1.5) * every

    def _put(
        self, arm: str, fault: wire.SimFaultName, dxl_id: int = -1, count: int = 1, duration_ms: float = 0.0
    ) -> None:
        self._seq += 1
        self._pubs[arm].put(
            wire.encode(
                wire.SimFaultRequest(
                    seq=self._seq,
                    stamp_ns=rig_clock.now_ns(),
                    arm=arm,
                    fault=fault,
                    dxl_id=dxl_id,
                    count=count,
                    duration_ms=duration_ms,
                )
            )
        )

    def maybe_inject(self, now: float) -> None:
        if now < self.next_t:
            return
        self.next_t = self._draw(now)
        rng, rig = self.rng, self.h.rig
        arm = rng.choice(list(rig.arms))
        ids = [j.dxl_id for j in rig.arm(arm).bus.joints]
        budget = rig.arm(arm).bus.error_budget
        kinds: tuple[wire.SimFaultName, ...] = ("drop", "corrupt", "freeze")
        kind = rng.choices(kinds, weights=(45, 45, 10))[0]
        if kind == "freeze":
            dxl_id = rng.choice(ids)
            self._put(arm, "freeze", dxl_id, duration_ms=self.config.freeze_ms)
        else:
            n = rng.randint(1, max(1, min(3, budget.retries_per_tick)))
            self._put(arm, kind, rng.choice([*ids, -1]), n)
        self.counts[kind] += 1

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()


class Recoverer:
    """The soak's operator: after a latched fault it sends ``ControlRequest.recover`` (at most every
    ``every_s`` per arm), so the run goes on and counts the fault instead of ending there."""

    def __init__(self, h: RigHarness, every_s: float = 2.0) -> None:
        self.h, self.every_s = h, every_s
        self.sent = 0
        self._last: dict[str, float] = {}

    def check(self, now: float) -> None:
        for arm, st in list(self.h.recorder.latest_state.items()):
            if st.fault and now - self._last.get(arm, -1e9) >= self.every_s:
                self._last[arm] = now
                self.sent += 1
                logger.warning("%s latched a fault (%s); sending recover", arm, st.fault[:160])
                self.h.recorder.control(recover=[arm])


def load_avg() -> float:
    try:
        with open("/proc/loadavg") as f:
            return float(f.read().split()[0])
    except (OSError, ValueError):
        return math.nan


def pin_autogroup_priority(pids: list[int]) -> int:
    """Give each process's scheduler autogroup the process's own niceness; the count done.

    With ``kernel.sched_autogroup_enabled`` (the default on desktop and many server kernels)
    every session is one scheduling group and competes as a whole at the group's niceness, so
    the ``nice -n -10`` of a rig process started in its own session (the launcher's children)
    would not count against other sessions' work. Needs root (or CAP_SYS_NICE) for negative values.
    """
    done = 0
    for pid in pids:
        try:
            done += set_priority(pid, os.getpriority(os.PRIO_PROCESS, pid))
        except OSError:
            pass
    return done


def _new_errors(states: list[wire.ArmState], before: int) -> tuple[int, int]:
    """Bus errors counted in ``states`` after ``before`` (a drop means the counter restarted)."""
    new, prev = 0, before
    for s in states:
        new += s.bus_errors - prev if s.bus_errors >= prev else s.bus_errors
        prev = s.bus_errors
    return new, prev


def _arm_window(states: list[wire.ArmState], leader: bool, new_errors: int = 0) -> ArmWindow:
    rates = [s.tick_rate_hz for s in states]
    lat = [s.latency_ns / 1e6 for s in states if s.latency_ns >= 0] if leader else []
    return ArmWindow(
        states=len(states),
        rate_p50_hz=percentile(rates, 50),
        rate_p1_hz=percentile(rates, 1),
        latency_p50_ms=percentile(lat, 50),
        latency_p99_ms=percentile(lat, 99),
        holds=sum(s.holding for s in states),
        faulted=sum(bool(s.fault) for s in states),
        bus_errors=states[-1].bus_errors if states else 0,
        new_bus_errors=new_errors,
    )


def run_soak(rig: RigConfig, config: SoakConfig, stop: threading.Event, out=print) -> dict:
    """Run the soak; returns the JSON-able result (samples, per-minute table, verdict). The progress
    is logged; the report (table, verdict, what was rejected, held and latched) goes to ``out``."""
    rng = random.Random(config.seed)
    leaders = [p.leader for p in rig.pairs]
    samples: list[Sample] = []
    latency: dict[int, list[float]] = {}
    rates: dict[int, dict[str, list[float]]] = {}
    faults_seen: set[str] = set()
    hold_reasons: Counter = Counter()
    last_errors: dict[str, int] = {}
    with RigHarness(rig, emulators="processes") as h:
        mon, inj, rec = Monitor(h), FaultInjector(h, config, rng), Recoverer(h)
        procs = {c.name: c.proc.pid for _, c in h.launcher.children}
        pinned = pin_autogroup_priority(list(procs.values()))
        procs["soak"] = os.getpid()
        cpu0 = {n: _cpu_s(p) for n, p in procs.items()}
        t0 = t_last = time.monotonic()
        next_sample = t0 + config.sample_every_s
        mon.take()
        arm_rates = ", ".join(f"{a} {rig.arm(a).rate_hz:g} Hz" for a in rig.arms)
        logger.info(
            "rig %r up (%s); running %.1f min, a fault every ~%g s; autogroup priority set for %d of %d processes",
            rig.name,
            arm_rates,
            config.seconds / 60,
            config.fault_every_s,
            pinned,
            len(procs),
        )
        try:
            while not stop.wait(0.05):
                now = time.monotonic()
                phase = 2 * math.pi * (now - t0) / config.push_period_s
                for leader in leaders:
                    n = rig.arm(leader).n_joints
                    h.recorder.push(leader, [config.push_n_m * math.sin(phase)] + [0.0] * (n - 1))
                inj.maybe_inject(now)
                rec.check(now)
                if now < next_sample and now - t0 < config.seconds:
                    continue
                next_sample += config.sample_every_s
                win, gated = mon.take()
                span = max(now - t_last, 1e-6)
                cpu1 = {n: _cpu_s(p) if os.path.exists(f"/proc/{p}") else math.nan for n, p in procs.items()}
                arms = {}
                for a in rig.arms:
                    new, last_errors[a] = _new_errors(win[a], last_errors.get(a, 0))
                    arms[a] = _arm_window(win[a], a in leaders, new)
                minute = int((now - t0) // 60)
                for a, states in win.items():
                    rates.setdefault(minute, {}).setdefault(a, []).extend(s.tick_rate_hz for s in states)
                    faults_seen.update(s.fault for s in states if s.fault)
                    hold_reasons.update(f"{a}: " + _DIGITS.sub("#", s.hold_reason) for s in states if s.holding)
                    if a in leaders:
                        latency.setdefault(minute, []).extend(s.latency_ns / 1e6 for s in states if s.latency_ns >= 0)
                st = mon.status
                s = Sample(
                    t_s=now - t0,
                    rss_mb={n: rss_mb(p) for n, p in procs.items()},
                    cpu_percent={n: 100.0 * (cpu1[n] - cpu0[n]) / span for n in procs},
                    arms=arms,
                    rejected=(sum(st.rejected.values()) if st else 0)
                    + sum(getattr(m, "rejected", 0) for m in h.recorder.latest_state.values()),
                    gated_off=gated,
                    faults_injected=dict(inj.counts),
                    dead=[c.name for c in h.launcher.dead()],
                    recovers=rec.sent,
                    load_avg_1min=load_avg(),
                    rejected_by_reason=dict(st.rejected) if st else {},
                )
                samples.append(s)
                cpu0, t_last = cpu1, now
                logger.info(
                    "%s",
                    f"{s.t_s / 60:5.1f} min: "
                    + "; ".join(
                        f"{a} {w.rate_p50_hz:.0f} Hz ({w.states} states, {w.holds} held, {w.new_bus_errors} bus errors)"
                        for a, w in arms.items()
                    )
                    + f"; latency p50 {percentile(latency.get(minute, []), 50):.2f} ms; rejected {s.rejected}; "
                    f"faults injected {sum(inj.counts.values())}; load {s.load_avg_1min:.1f}"
                    + (f"; DEAD {s.dead}" if s.dead else ""),
                )
                if s.dead or now - t0 >= config.seconds:
                    break
        finally:
            inj.close()
            mon.close()
    duration = samples[-1].t_s if samples else 0.0
    v = verdict(samples, latency, duration)
    table = minute_table(samples, latency, rates, leaders[0])
    for line in table + format_verdict(v):
        out(line)
    if samples and samples[-1].rejected_by_reason:
        out(
            "[soak] rejected by the coordinator: "
            + ", ".join(f"{r} x{n}" for r, n in sorted(samples[-1].rejected_by_reason.items()))
        )
    if hold_reasons:
        out("[soak] held ticks by reason: " + "; ".join(f"{r} x{n}" for r, n in hold_reasons.most_common(8)))
    if faults_seen:
        out("[soak] latched faults seen: " + " | ".join(sorted(faults_seen))[:600])
    return {
        "rig": rig.name,
        "rate_hz": {a: rig.arm(a).rate_hz for a in rig.arms},
        "seconds": duration,
        "seed": config.seed,
        "fault_every_s": config.fault_every_s,
        "samples": msgspec.to_builtins(samples),
        "table": table,
        "verdict": msgspec.to_builtins(v),
        "faults_seen": sorted(faults_seen),
        "hold_reasons": dict(hold_reasons.most_common(20)),
    }


def main(config: SoakConfig, stop: threading.Event | None = None) -> int:
    rig = load_rig(Path(config.config) if config.config else shipped_config(config.rig))
    if config.rate_hz is not None:
        rig = with_rate(rig, config.rate_hz)
    stop = stop or threading.Event()
    previous = install_stop_handlers(stop)
    try:
        result = run_soak(rig, config, stop)
    finally:
        restore_handlers(previous)
    if config.json_path:
        Path(config.json_path).write_bytes(msgspec.json.format(msgspec.json.encode(result), indent=2))
    return 0 if result["verdict"]["passed"] else 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = SoakConfig()
    p.add_argument("--rig", default=d.rig, help=f"shipped rig (default {d.rig})")
    p.add_argument(
        "--config", type=cli_types.rig_config, help="a rig config file (or a shipped rig's name) instead of --rig"
    )
    length = p.add_mutually_exclusive_group()
    length.add_argument("--minutes", type=cli_types.positive_float, help="length of the run (default 30)")
    length.add_argument("--seconds", type=cli_types.positive_float, help="length of the run in seconds (short checks)")
    p.add_argument("--rate-hz", type=cli_types.positive_float, help="loop rate of every arm (default: the config's)")
    p.add_argument(
        "--fault-every-s",
        type=cli_types.positive_float,
        default=d.fault_every_s,
        help=f"mean time between injected faults, 0 for none (default {d.fault_every_s:g})",
    )
    p.add_argument(
        "--sample-every-s",
        type=cli_types.positive_float,
        default=d.sample_every_s,
        help=f"sampling period of the figures (default {d.sample_every_s:g})",
    )
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the fault schedule")
    p.add_argument("--json", dest="json_path", metavar="OUT", help="write samples, table and verdict as JSON")


def run(args: argparse.Namespace) -> int:
    seconds = args.seconds if args.seconds is not None else 60.0 * (args.minutes if args.minutes is not None else 30.0)
    return main(
        SoakConfig(
            rig=args.rig,
            config=args.config,
            seconds=seconds,
            rate_hz=args.rate_hz,
            fault_every_s=args.fault_every_s,
            sample_every_s=args.sample_every_s,
            seed=args.seed,
            json_path=args.json_path,
        )
    )
