"""Figures of a soak run (``igbt soak``): per-window samples, the per-minute table, the verdict.

Pure functions over :class:`Sample` lists, so the table and the verdict can be checked
without a rig. Memory growth is the slope of a least-squares line through each process's
RSS against time (MB/min, after the warm-up minute when the run is long enough);
latency drift compares the leader latency median of the first and the last five
minutes (of the first and last third for runs shorter than 15 minutes).
"""

from __future__ import annotations

import math

import msgspec
import numpy as np


class ArmWindow(msgspec.Struct, kw_only=True):
    """One arm over one sampling window."""

    states: int
    """States received in the window."""
    rate_p50_hz: float
    rate_p1_hz: float
    """Of the agent's own ``tick_rate_hz`` in its states."""
    latency_p50_ms: float = math.nan
    latency_p99_ms: float = math.nan
    """Leader latency (follower bus read to leader bus write), NaN on followers."""
    holds: int = 0
    """States with ``holding`` set."""
    faulted: int = 0
    """States with a latched ``fault``."""
    bus_errors: int = 0
    """The agent's cumulative transient bus errors at the end of the window."""
    new_bus_errors: int = 0
    """Bus errors during the window (the agent's counter starts again after a reconnect)."""


class Sample(msgspec.Struct, kw_only=True):
    """Everything measured at one sampling instant (every ~10 s)."""

    t_s: float
    """Since the start of the measurement."""
    rss_mb: dict[str, float]
    """Per process (VmRSS)."""
    cpu_percent: dict[str, float]
    """Per process, over the window (100 = one core)."""
    arms: dict[str, ArmWindow]
    rejected: int
    """Rejected messages: the coordinator's count (all reasons) plus each agent's."""
    gated_off: int
    """Coordinator statuses in the window with a pair gated off."""
    faults_injected: dict[str, int]
    """Cumulative injected faults by kind."""
    dead: list[str]
    """Processes that had exited by this sample."""
    rejected_by_reason: dict[str, int] = {}
    """The coordinator's rejected-message counts by reason (cumulative)."""
    recovers: int = 0
    """Cumulative recover requests the soak sent after latched faults."""
    load_avg_1min: float = 0.0
    """The machine's 1-minute load average (other work competes for the cores)."""


class Verdict(msgspec.Struct, kw_only=True):
    passed: bool
    crashed: list[str]
    latched_faults: int
    """States that carried a latched fault (the rig did not ride through)."""
    recovers: int
    rss_slope_mb_per_min: dict[str, float]
    latency_first_p50_ms: float
    latency_last_p50_ms: float
    latency_first_p99_ms: float
    latency_last_p99_ms: float
    notes: list[str]


def percentile(values, q: float) -> float:
    a = np.asarray(values, dtype=float)
    return float(np.percentile(a, q)) if a.size else math.nan


def rss_slopes(samples: list[Sample], warmup_s: float = 60.0) -> dict[str, float]:
    """Slope (MB/min) of a linear fit of RSS against time, per process."""
    use = [s for s in samples if s.t_s >= warmup_s]
    if len(use) < 3:
        use = samples
    out: dict[str, float] = {}
    names = sorted({n for s in use for n in s.rss_mb})
    for name in names:
        pts = [(s.t_s / 60.0, s.rss_mb[name]) for s in use if name in s.rss_mb]
        if len(pts) < 2:
            out[name] = math.nan
            continue
        t, m = np.array(pts).T
        out[name] = float(np.polyfit(t, m, 1)[0]) if np.ptp(t) > 0 else math.nan
    return out


def minute_table(
    samples: list[Sample], latency: dict[int, list[float]], rates: dict[int, dict[str, list[float]]], leader: str
) -> list[str]:
    """One line per minute: RSS per process (last sample), leader rate p50/p1, latency p50/p99."""
    if not samples:
        return ["(no samples)"]
    procs = sorted({n for s in samples for n in s.rss_mb})
    head = (
        "min | "
        + " ".join(f"{p[:11]:>11}" for p in procs)
        + " | rate p50/p1 Hz | latency p50/p99 ms | errs holds | load"
    )
    lines = [head, "-" * len(head)]
    by_min: dict[int, list[Sample]] = {}
    for s in samples:
        by_min.setdefault(int(s.t_s // 60), []).append(s)
    for m in sorted(by_min):
        last = by_min[m][-1]
        rss = " ".join(f"{last.rss_mb.get(p, math.nan):>9.1f}MB" for p in procs)
        r = rates.get(m, {}).get(leader, [])
        lat = latency.get(m, [])
        errs = sum(a.new_bus_errors for s in by_min[m] for a in s.arms.values())
        holds = sum(a.holds for s in by_min[m] for a in s.arms.values())
        lines.append(
            f"{m:>3} | {rss} | {percentile(r, 50):6.0f} / {percentile(r, 1):4.0f} | "
            f"{percentile(lat, 50):7.2f} / {percentile(lat, 99):6.2f} | {errs:5d} {holds:5d} | "
            f"{last.load_avg_1min:4.1f}"
        )
    return lines


def verdict(
    samples: list[Sample], latency: dict[int, list[float]], duration_s: float, max_slope_mb_per_min: float = 0.5
) -> Verdict:
    """Pass when nothing died, no fault latched, RSS does not grow and latency does not drift."""
    notes: list[str] = []
    crashed = sorted({d for s in samples for d in s.dead})
    latched = sum(a.faulted for s in samples for a in s.arms.values())
    recovers = samples[-1].recovers if samples else 0
    slopes = rss_slopes(samples)
    minutes = duration_s / 60.0
    span = 5.0 if minutes >= 15 else max(minutes / 3.0, 1e-9)
    first = [v for m, vals in latency.items() if m < span for v in vals]
    last = [v for m, vals in latency.items() if m + 1 > minutes - span for v in vals]
    f50, l50 = percentile(first, 50), percentile(last, 50)
    f99, l99 = percentile(first, 99), percentile(last, 99)
    passed = not crashed and latched == 0
    if crashed:
        notes.append(f"processes died: {', '.join(crashed)}")
    if latched:
        notes.append(
            f"{latched} states carried a latched fault (the rig did not ride through); "
            f"the soak sent {recovers} recover request(s) to go on"
        )
    # the soak's own process keeps the figures it reports: it grows by design and is not judged
    grows = {n: v for n, v in slopes.items() if n != "soak" and math.isfinite(v) and v > max_slope_mb_per_min}
    if grows and minutes < 5:
        notes.append(
            "memory grows during warm-up (not judged under 5 minutes): "
            + ", ".join(f"{n} {v:+.2f} MB/min" for n, v in grows.items())
        )
    elif grows:
        passed = False
        notes.append("memory grows: " + ", ".join(f"{n} {v:+.2f} MB/min" for n, v in grows.items()))
    if math.isfinite(f50) and math.isfinite(l50) and l50 > 1.5 * f50 + 0.5:
        passed = False
        notes.append(f"latency drifts: p50 {f50:.2f} ms -> {l50:.2f} ms")
    if minutes < 10:
        notes.append(f"a {minutes:.1f}-minute run: too short to judge slow growth (30 minutes is the target)")
    return Verdict(
        passed=passed,
        crashed=crashed,
        latched_faults=latched,
        recovers=recovers,
        rss_slope_mb_per_min=slopes,
        latency_first_p50_ms=f50,
        latency_last_p50_ms=l50,
        latency_first_p99_ms=f99,
        latency_last_p99_ms=l99,
        notes=notes,
    )


def format_verdict(v: Verdict) -> list[str]:
    slopes = ", ".join(f"{n} {s:+.3f}" for n, s in sorted(v.rss_slope_mb_per_min.items()))
    lines = [
        f"verdict: {'PASS' if v.passed else 'FAIL'}",
        f"  crashed: {', '.join(v.crashed) or 'none'}; states with a latched fault: {v.latched_faults} "
        f"(recover requests: {v.recovers})",
        f"  memory growth (MB/min, linear fit): {slopes}",
        f"  leader latency p50 {v.latency_first_p50_ms:.2f} -> {v.latency_last_p50_ms:.2f} ms, "
        f"p99 {v.latency_first_p99_ms:.2f} -> {v.latency_last_p99_ms:.2f} ms (first vs last window)",
    ]
    lines += [f"  note: {n}" for n in v.notes]
    return lines
