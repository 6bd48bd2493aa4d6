"""Benchmark the running system: achieved loop rate, tick jitter, end-to-end latency, CPU.

Each case runs a whole rig on emulated buses (router, coordinator, one agent and
one ``igbt emulate`` process per arm, all real processes over loopback Zenoh,
via :class:`server.experiments.harness.RigHarness`) with every arm's loop rate
set to the case's rate, pushes the leaders to and fro so that commands flow, and measures
over a window:

- achieved loop rate per arm: states published per second (one per tick);
- tick jitter: the spread of the interval between consecutive bus reads
  (``ArmState.stamp_ns``), p50 and p99 of ``|interval - period|``;
- end-to-end latency: the leader's ``latency_ns`` (from the follower's bus read
  to the leader's bus write that used it), p50 and p99;
- CPU per process: user + system time from ``/proc/<pid>/stat`` over the window;
- the CPU budget (issue 17): CPU microseconds per unit of work, which do not depend on how fast
  the loops ran: per tick for each agent (its states published in the window), per command for
  the coordinator (commands from its status's rate), per served packet for each emulated bus (the
  packets it reports at exit, over its agent's ticks), and the router's share of a core. With real
  motors there is no emulator: the agent and coordinator figures are the ones that stay.

Figures are printed and can be written as JSON; docs/performance.md records them.
"""

from __future__ import annotations

import argparse
import os
import re
import threading
import time
from pathlib import Path

import msgspec
import numpy as np

from agents import cli_types
from agents.config import RigConfig, load_rig, shipped_config
from server.experiments.harness import RigHarness


class CaseResult(msgspec.Struct, frozen=True):
    rig: str
    target_rate_hz: float
    rate_hz: dict[str, float]
    jitter_p50_us: dict[str, float]
    jitter_p99_us: dict[str, float]
    latency_p50_ms: float
    latency_p99_ms: float
    cpu_percent: dict[str, float]
    holds: dict[str, int]
    """Ticks per arm in which the agent held (deadman, stale, a refused goal) during the window."""
    agent_us_per_tick: dict[str, float] = {}
    coordinator_us_per_command: float = float("nan")
    emulator_us_per_packet: dict[str, float] = {}
    emulator_packets_per_tick: dict[str, float] = {}
    router_percent: float = float("nan")


class BenchConfig(msgspec.Struct, frozen=True, kw_only=True):
    rigs: tuple[str, ...] = ("xm430_pair", "koch")
    rates_hz: tuple[float, ...] = (100.0, 500.0, 1000.0)
    seconds: float = 5.0
    warmup_s: float = 2.0
    json_path: str | None = None
    flame_dir: str | None = None


def with_rate(rig: RigConfig, rate_hz: float) -> RigConfig:
    arms = {name: msgspec.structs.replace(arm, rate_hz=rate_hz) for name, arm in rig.arms.items()}
    return msgspec.structs.replace(rig, arms=arms)


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _served_packets(lines: list[str]) -> int | None:
    """The packet count of an ``igbt emulate`` exit line (agents/sim/emulate_cli.py's served_summary)."""
    for line in reversed(lines):
        m = re.search(r"served (\d+) packets", line)
        if m:
            return int(m.group(1))
    return None


PUSH_N_M = 0.05
"""The virtual operator's torque on each leader's first joint while a case runs."""
SWAY_HALF_PERIOD_S = 0.5
"""The push changes sign this often: the leader sways about where it started. A constant push winds
a joint without gravity (Koch's shoulder pan) to its limit, and the follower then holds
("ramp refused": the goal is outside its limits), so no commands flowed in the window."""


def _sway(rec, rig: RigConfig, done: threading.Event) -> None:
    sign = 1.0
    while True:
        for pair in rig.pairs:
            n = rig.arm(pair.leader).n_joints
            rec.push(pair.leader, [sign * PUSH_N_M] + [0.0] * (n - 1))
        if done.wait(SWAY_HALF_PERIOD_S):
            return
        sign = -sign


def run_case(
    rig: RigConfig, rate_hz: float, seconds: float, warmup_s: float, flame_dir: Path | None = None
) -> CaseResult:
    rig = with_rate(rig, rate_hz)
    with RigHarness(rig, emulators="processes") as h:
        rec = h.recorder
        swaying = threading.Event()
        sway = threading.Thread(target=_sway, args=(rec, rig, swaying), name="sway", daemon=True)
        sway.start()
        time.sleep(warmup_s)
        procs = {c.name: c.proc.pid for _, c in h.launcher.children if c.proc.poll() is None}
        buses = {c.name: c for kind, c in h.launcher.children if kind == "emulate"}
        cpu0 = {n: _cpu_s(p) for n, p in procs.items()}
        flames = None
        if flame_dir is not None:
            from server.flamegraphs import FlameGraphs

            flames = FlameGraphs(flame_dir, f"{rig.name}-{rate_hz:g}Hz", procs, seconds)
        t0 = time.monotonic()
        rec.start_recording()
        time.sleep(seconds)
        rec.stop_recording()
        swaying.set()
        sway.join()
        span = time.monotonic() - t0
        if flames is not None:
            for svg in flames.wait():
                print(f"flame graph: {svg}", flush=True)
        cpu_s = {n: _cpu_s(p) - cpu0[n] for n, p in procs.items() if os.path.exists(f"/proc/{p}")}
        states = {a: list(v) for a, v in rec.states.items()}
        statuses = list(rec.statuses)
        ticks_total = {a: s.seq + 1 for a, s in rec.latest_state.items()}
    cpu = {n: 100.0 * v / span for n, v in cpu_s.items()}
    rate, j50, j99, holds = {}, {}, {}, {}
    period_ns = 1e9 / rate_hz
    for arm, hist in states.items():
        if len(hist) < 3:
            rate[arm], j50[arm], j99[arm], holds[arm] = 0.0, float("nan"), float("nan"), 0
            continue
        stamps = np.array([s.stamp_ns for s in hist], dtype=float)
        seqs = np.array([s.seq for s in hist], dtype=float)
        rate[arm] = float((seqs[-1] - seqs[0]) / ((stamps[-1] - stamps[0]) / 1e9))
        dev = np.abs(np.diff(stamps) - period_ns) / 1e3
        j50[arm], j99[arm] = float(np.percentile(dev, 50)), float(np.percentile(dev, 99))
        holds[arm] = sum(1 for s in hist if s.holding)
    lat = np.array([s.latency_ns for p in rig.pairs for s in states[p.leader] if s.latency_ns >= 0], dtype=float)
    l50, l99 = (
        (float(np.percentile(lat, 50)) / 1e6, float(np.percentile(lat, 99)) / 1e6)
        if lat.size
        else (float("nan"), float("nan"))
    )
    # The CPU budget: CPU time over the work done in the same window.
    ticks = {a: rate[a] * span for a in rig.arms}
    agent_us = {a: 1e6 * cpu_s[a] / ticks[a] for a in rig.arms if a in cpu_s and ticks[a] > 0}
    commands = float(np.mean([st.rate_hz for st in statuses])) * span if statuses else 0.0
    coord_us = 1e6 * cpu_s["coordinator"] / commands if commands > 0 and "coordinator" in cpu_s else float("nan")
    per_tick, emu_us = {}, {}
    for arm in rig.arms:
        bus = buses.get(f"bus-{arm}")
        packets = _served_packets(bus.lines) if bus is not None else None
        if packets and ticks_total.get(arm) and ticks[arm] > 0 and f"bus-{arm}" in cpu_s:
            per_tick[arm] = packets / ticks_total[arm]
            emu_us[arm] = 1e6 * cpu_s[f"bus-{arm}"] / (ticks[arm] * per_tick[arm])
    return CaseResult(
        rig.name,
        rate_hz,
        rate,
        j50,
        j99,
        l50,
        l99,
        cpu,
        holds,
        agent_us_per_tick=agent_us,
        coordinator_us_per_command=coord_us,
        emulator_us_per_packet=emu_us,
        emulator_packets_per_tick=per_tick,
        router_percent=cpu.get("router", float("nan")),
    )


def format_case(r: CaseResult) -> str:
    arms = ", ".join(
        f"{a} {v:.0f} Hz (jitter p50 {r.jitter_p50_us[a]:.0f} / p99 {r.jitter_p99_us[a]:.0f} us, "
        f"{r.holds[a]} held ticks)"
        for a, v in r.rate_hz.items()
    )
    cpu = ", ".join(f"{n} {v:.0f}%" for n, v in sorted(r.cpu_percent.items()))
    return (
        f"{r.rig} @ {r.target_rate_hz:g} Hz: {arms}; latency p50 {r.latency_p50_ms:.2f} ms, "
        f"p99 {r.latency_p99_ms:.2f} ms; CPU {cpu}\n  {format_budget(r)}"
    )


def format_budget(r: CaseResult) -> str:
    """The CPU budget line: per tick, per command, per served packet, and the router's share."""
    agents = ", ".join(f"{a} {us:.0f}" for a, us in sorted(r.agent_us_per_tick.items())) or "n/a"
    buses = (
        ", ".join(
            f"{a} {us:.0f} ({r.emulator_packets_per_tick[a]:.1f} packets/tick)"
            for a, us in sorted(r.emulator_us_per_packet.items())
        )
        or "n/a"
    )
    return (
        f"CPU budget: agents {agents} us/tick; coordinator {r.coordinator_us_per_command:.0f} us/command; "
        f"emulated buses {buses} us/packet; router {r.router_percent:.0f} % of a core"
    )


def main(config: BenchConfig) -> list[CaseResult]:
    results = []
    for rig_name in config.rigs:
        rig = load_rig(shipped_config(rig_name) if not rig_name.endswith(".toml") else Path(rig_name))
        for rate in config.rates_hz:
            flames = Path(config.flame_dir) if config.flame_dir else None
            r = run_case(rig, rate, config.seconds, config.warmup_s, flames)
            print(format_case(r), flush=True)
            results.append(r)
    if config.json_path:
        Path(config.json_path).write_bytes(msgspec.json.format(msgspec.json.encode(results), indent=2))
    return results


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = BenchConfig()
    p.add_argument(
        "--rig",
        action="append",
        dest="rigs",
        metavar="NAME",
        help=f"shipped rig or config file (repeatable; default {', '.join(d.rigs)})",
    )
    p.add_argument(
        "--rate",
        action="append",
        type=cli_types.positive_float,
        dest="rates",
        metavar="HZ",
        help=f"loop rate of every arm (repeatable; default {', '.join(f'{r:g}' for r in d.rates_hz)})",
    )
    p.add_argument("--seconds", type=cli_types.positive_float, default=d.seconds, help="measurement window per case")
    p.add_argument(
        "--peer",
        action="store_true",
        help="instead: LeRobot's way of driving a bus (Sync Read of positions, Sync Write of goals) next to "
        "ours, on one emulated bus per rig, and the ratio (server/bench_peer.py)",
    )
    p.add_argument("--json", dest="json_path", metavar="PATH", help="write the results as JSON")
    p.add_argument(
        "--flamegraphs",
        dest="flame_dir",
        metavar="DIR",
        help="also record a py-spy flame graph of each process over the window, as DIR/<rig>-<rate>Hz-<process>.svg "
        "(py-spy takes CPU: publish rates from a run without it)",
    )


def run(args: argparse.Namespace) -> int:
    d = BenchConfig()
    if args.peer:
        from server.bench_peer import format_peer, run_peer

        peers = []
        for rig_name in args.rigs or d.rigs:
            rig = load_rig(shipped_config(rig_name) if not rig_name.endswith(".toml") else Path(rig_name))
            follower = rig.pairs[0].follower
            r = run_peer(rig, follower, args.seconds)
            print(format_peer(r), flush=True)
            peers.append(r)
        if args.json_path:
            Path(args.json_path).write_bytes(msgspec.json.format(msgspec.json.encode(peers), indent=2))
        return 0
    main(
        BenchConfig(
            rigs=tuple(args.rigs or d.rigs),
            rates_hz=tuple(args.rates or d.rates_hz),
            seconds=args.seconds,
            json_path=args.json_path,
            flame_dir=args.flame_dir,
        )
    )
    return 0
