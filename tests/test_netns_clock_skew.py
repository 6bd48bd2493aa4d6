"""Teleop across machines whose wall clocks disagree by seconds, and step (issue 16 part 2).

The rig of tests/test_netns_teleop.py (server/netbench/rig.py: each agent in its own network
namespace, router and coordinator in a third, over the impaired links, here left clean). The
leader agent's process runs with its wall clock 5 s ahead, the follower's 5 s behind
(tests/support/clock_skew.c, LD_PRELOAD: CLOCK_REALTIME, gettimeofday and time offset, monotonic
and sleeps real, the way a machine with a wrong clock is). The router, the coordinator (the rig
clock's reference) and the emulated buses keep the real clock. Before rig time, every command
would have looked 5 s late to the leader's agent (``.late``), every follower state 5 s old to the
coordinator, and the leader's latency -10 s.

Then, during teleop, the follower's wall clock steps by 8 s and the coordinator's by 3 s (as
chrony's makestep or ``date -s`` would). Skips unless root with ``ip netns`` and a C compiler.
"""

from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

import pytest
from clock_skew import Skew, build
from clock_skew import unavailable as no_compiler

from agents import messages as wire
from server.launcher import wait_for
from server.netbench.netns import sweep_stale, unavailable
from server.netbench.rig import EMULATED_BUS_TOLERANCE, NetnsRig, Proc, episodes, measure, rig_variant

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "xm430_pair.toml"
S = 1_000_000_000
SKEW_NS = {"leader": 5 * S, "follower": -5 * S, "coordinator": 0}
"""Each process's wall clock minus the real one."""
OFFSET_TOLERANCE_MS = 20.0
RESULTS: dict[str, dict] = {}

pytestmark = [pytest.mark.slow, pytest.mark.system]


class SkewedRig(NetnsRig):
    """The namespace rig with a wall-clock offset on some of its processes (by process name)."""

    def __init__(self, config: Path, skews: dict[str, Skew]) -> None:
        super().__init__(config)
        self.skews = skews

    def _python(self, role: str, name: str, kind: str, args: list[str], ready: str) -> Proc:
        skew = self.skews.get(name)
        if skew is None:
            return super()._python(role, name, kind, args, ready)
        p = Proc(name, self.topo.exec_argv(role, skew.argv([sys.executable, *args])), ready)
        self.procs.append((kind, p))
        return p


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    why = unavailable(need_iptables=False) or no_compiler()
    if why:
        pytest.skip(why)
    sweep_stale()
    folder = tmp_path_factory.mktemp("skew")
    library = build()
    skews = {name: Skew(folder, name, ns, library) for name, ns in SKEW_NS.items()}
    config = rig_variant(CONFIG, folder / CONFIG.name, None, EMULATED_BUS_TOLERANCE)
    with SkewedRig(config, skews) as r:
        r.start_operator()
        time.sleep(2.0)  # past the start-up burst of every process
        yield r
    if RESULTS:
        print("\nclock-skew figures:")
        for name, figures in RESULTS.items():
            print(f"  {name}: {figures}")


def _statuses(rig: NetnsRig, t0_ns: int, t1_ns: int | None = None) -> list[wire.CoordinatorStatus]:
    return [s for s in list(rig.statuses) if s.stamp_ns >= t0_ns and (t1_ns is None or s.stamp_ns <= t1_ns)]


def _figure_ms(reason: str) -> float:
    """The first "N ms" in a hold or gate-off reason (0 when there is none)."""
    m = re.search(r"(\d+) ms", reason)
    return float(m.group(1)) if m else 0.0


def _misjudged(reasons: list[str]) -> list[str]:
    """Reasons that a clock skew would give: commands "late" or states "old" by about a second or more.

    A starved 2-core machine can make a command 60 ms late or a state 40 ms old for real; a
    skew of seconds shows as thousands of ms."""
    return [r for r in reasons if ("commands arrive" in r or " old" in r) and _figure_ms(r) >= 500.0]


def test_five_seconds_of_skew_either_way_changes_nothing(rig: SkewedRig) -> None:
    t0 = time.time_ns()
    f = measure(rig, 5.0)
    t1 = time.time_ns()
    st = _statuses(rig, t0, t1)
    assert st, f"no coordinator status in the window\n{rig.tails()}"
    leader_off = [s.clock_offset_ms.get("leader", float("nan")) for s in st]
    follower_off = [s.clock_offset_ms.get("follower", float("nan")) for s in st]
    rtt = [s.clock_rtt_ms.get(a, -1.0) for s in st for a in ("leader", "follower")]
    age = [v for s in st for v in s.state_age_ms.values()]
    holds = episodes(rig.probe("follower"), t0, t1) + episodes(rig.probe("leader"), t0, t1)
    gate_reasons = [s.pairs[0].reason for s in st if s.pairs[0].gated_off]
    RESULTS["+5 s leader, -5 s follower"] = figures = {
        "leader_offset_err_ms": max(abs(v + 5000.0) for v in leader_off),
        "follower_offset_err_ms": max(abs(v - 5000.0) for v in follower_off),
        "clock_rtt_ms_max": max(rtt),
        "clock_rtt_ms_min": min(rtt),
        "state_age_ms_p50": sorted(age)[len(age) // 2],
        "state_age_ms_max": max(age),
        "latency_p50_ms": f["latency_p50_ms"],
        "latency_p99_ms": f["latency_p99_ms"],
        "follower_held_ms": f["follower_held_ms"],
        "gated_off_fraction": f["gated_off_fraction"],
        "rejected": st[-1].rejected,
    }
    # The published estimates (rig time minus each machine's wall clock) are the true offsets.
    assert figures["leader_offset_err_ms"] < OFFSET_TOLERANCE_MS, figures
    assert figures["follower_offset_err_ms"] < OFFSET_TOLERANCE_MS, figures
    assert figures["clock_rtt_ms_min"] >= 0.0 and figures["clock_rtt_ms_max"] < 1000.0, figures
    # Nothing judged late or stale by seconds; ages and latencies are the link's, not the skew's.
    assert not _misjudged([r for _, _, r in holds] + gate_reasons), (holds, gate_reasons)
    assert figures["state_age_ms_p50"] < 100.0 and figures["state_age_ms_max"] < 1000.0, figures
    assert 0.0 < figures["latency_p50_ms"] < 100.0 and figures["latency_p99_ms"] < 1000.0, figures
    assert not any(k.endswith((".future", ".late")) for k in st[-1].rejected), st[-1].rejected
    # And teleop ran: engaged most of the window (loose: a starved machine holds now and then).
    assert f["gated_off_fraction"] < 0.5 and f["follower_held_ms"] < 0.5 * 5000.0, figures
    assert f["engaged_correlation"] > 0.3, f


def test_a_clock_step_during_teleop_is_absorbed_within_a_second(rig: SkewedRig) -> None:
    """The follower's wall clock steps from -5 s to +3 s, the coordinator's from 0 to +3 s."""
    t_step = time.time_ns()
    rig.skews["follower"].set(3 * S)
    rig.skews["coordinator"].set(3 * S)
    time.sleep(2.5)
    t_end = time.time_ns()
    st = _statuses(rig, t_step, t_end)
    assert st, f"no coordinator status after the step\n{rig.tails()}"

    def settled(s: wire.CoordinatorStatus) -> bool:
        return (
            abs(s.clock_offset_ms.get("follower", 0.0) + 3000.0) < OFFSET_TOLERANCE_MS
            and abs(s.clock_offset_ms.get("coordinator", 0.0) + 3000.0) < OFFSET_TOLERANCE_MS
            and abs(s.clock_offset_ms.get("leader", 0.0) + 5000.0) < OFFSET_TOLERANCE_MS
        )

    first = next((s for s in st if settled(s)), None)
    assert first is not None, f"the figures never showed the step: {st[-1].clock_offset_ms}"
    assert all(settled(s) for s in st[st.index(first) :]), "the figures did not stay with the step"
    holds = episodes(rig.probe("follower"), t_step, t_end) + episodes(rig.probe("leader"), t_step, t_end)
    gate_reasons = [s.pairs[0].reason for s in st if s.pairs[0].gated_off]
    settled_ms = (first.stamp_ns - t_step) / 1e6
    age_max_ms = max(v for s in st for v in s.state_age_ms.values())
    RESULTS["step: follower -5 s -> +3 s, coordinator 0 -> +3 s"] = figures = {
        "figures_settled_after_ms": settled_ms,
        "holds_start_ms_length_ms_reason": [(round((a - t_step) / 1e6), round((b - a) / 1e6), r) for a, b, r in holds],
        "state_age_ms_max": age_max_ms,
        "gated_off_fraction": sum(s.pairs[0].gated_off for s in st) / len(st),
    }
    # Rig time did not move (the coordinator's reference ignores its wall clock; the follower's
    # runs on its monotonic clock), so the figures change at once and nothing is misjudged.
    assert settled_ms < 1000.0, figures
    assert not _misjudged([r for _, _, r in holds] + gate_reasons), figures
    assert age_max_ms < 1000.0, figures
    # Any hold in the window has ended: teleop goes on.
    assert wait_for(lambda: not rig.statuses[-1].pairs[0].gated_off, 2.0), rig.statuses[-1].pairs[0].reason
    assert wait_for(lambda: not rig.probe("follower")[-1][2], 2.0), f"the follower holds: {rig.probe('follower')[-1]}"
    dead = [p.name for _, p in rig.procs if p.proc.poll() is not None]
    assert not dead, f"processes died: {dead}\n{rig.tails()}"


def test_the_skew_library_offsets_the_wall_clock_only(tmp_path: Path) -> None:
    """The test's own tool: wall clock offset and stepped, monotonic clock and sleeps real."""
    why = no_compiler()
    if why:
        pytest.skip(why)
    skew = Skew(tmp_path, "p", 5 * S, build())
    code = (
        "import time, threading\n"
        "m = time.monotonic_ns(); print(time.time_ns(), m, flush=True)\n"
        "time.sleep(0.3); threading.Event().wait(0.1)\n"
        "input(); print(time.time_ns(), time.monotonic_ns() - m, flush=True)\n"
    )
    p = Proc("skewed", skew.argv([sys.executable, "-u", "-c", code]), "")
    try:
        wait_for(lambda: len(p.lines) >= 1, 10)
        wall, _ = map(int, p.lines[0].split())
        assert abs(wall - time.time_ns() - 5 * S) < 0.5 * S
        skew.set(-2 * S)
        time.sleep(0.05)
        p.send("")
        assert wait_for(lambda: len(p.lines) >= 2, 10)
        wall, mono_elapsed = map(int, p.lines[1].split())
        assert abs(wall - time.time_ns() + 2 * S) < 0.5 * S
        assert 0.35 * S < mono_elapsed < 10 * S  # the sleeps slept, the monotonic clock did not jump
    finally:
        p.stop()
    assert os.path.exists(skew.path)
