"""Fault suite, processes and commands (issue 8, scenarios 3, 4, 7, 8) on the emulated XM430 pair:
a SIGKILLed agent and coordinator, far-apart arms at (re)start, and commands that jump or leave the
joint limits, sent by an impostor that takes the coordinator's place."""

from __future__ import annotations

import itertools
import signal
import time

import numpy as np
import pytest
from fault_rig import engaged, latest, pair, run  # noqa: F401 (run: the fixture)
from reliability import Stopwatch, record
from rig_runner import RigRun

from agents import messages as wire
from server.launcher import wait_for

pytestmark = [pytest.mark.slow, pytest.mark.system]


class Impostor:
    """Publishes ArmCommands for one arm as the coordinator would (tests only)."""

    def __init__(self, run: RigRun, arm: str) -> None:
        self.pub = run.observer.session.declare_publisher(wire.key(run.rig.name, arm, "command"), express=True)
        self.arm, self.seq = arm, 10_000_000

    def send(self, q: float, current: float = 1.0, seq: int | None = None, stamp_ns: int | None = None) -> int:
        self.seq += 1
        s = self.seq if seq is None else seq
        now = time.time_ns() if stamp_ns is None else stamp_ns
        self.pub.put(
            wire.encode(
                wire.ArmCommand(
                    seq=s,
                    stamp_ns=now,
                    arm=self.arm,
                    servo="position",
                    goal_position_rad=[q],
                    goal_current_a=[current],
                    source_stamp_ns=now,
                )
            )
        )
        return s

    def close(self) -> None:
        self.pub.undeclare()


def test_3_a_sigkilled_agent_gates_the_pair_off_and_its_restart_attaches_without_a_jerk(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    deadman_ms = run.rig.arm("follower").deadman_ms
    sw = Stopwatch().start()
    latest(run, "follower").proc.send_signal(signal.SIGKILL)
    t = sw.first(
        {
            "alive": lambda: not obs.status.alive.get("follower", True),
            "gate": lambda: pair(run).gated_off,
            "leader": lambda: obs.states["leader"].holding,
        },
        10,
    )
    assert None not in t.values(), t
    q_before = np.array(obs.worlds["follower"].q_rad)
    run.start_agent("follower")
    assert wait_for(lambda: engaged(run), 20), (obs.states["follower"].hold_reason, pair(run).reason)
    jerk = float(np.abs(np.array(obs.worlds["follower"].q_rad) - q_before).max())
    assert jerk < 0.03, f"the follower jumped {jerk:.3f} rad when its agent attached"
    record(
        3,
        "an agent SIGKILLed, then restarted",
        f"the coordinator sees it within one deadman period ({deadman_ms:.0f} ms) and gates off; the "
        "restarted agent attaches without a torque jerk",
        f"gate off {t['gate']:.0f} ms, liveliness lost {t['alive']:.0f} ms, leader holds {t['leader']:.0f} ms; "
        f"restart moved the follower {jerk * 1e3:.1f} mrad",
        t["gate"] <= deadman_ms,
        gate_off_ms=t["gate"],
        liveliness_lost_ms=t["alive"],
        restart_jerk_rad=jerk,
    )
    # The coordinator gates off once the state is stale_ms old; this observer sees it in the next
    # status, up to one status period later.
    seen_ms = run.rig.coordinator.stale_ms + 1e3 / run.rig.coordinator.status_rate_hz
    assert t["gate"] <= seen_ms, (
        f"gated off after {t['gate']:.0f} ms, more than stale_ms plus a status period ({seen_ms:.0f} ms)"
    )


def test_4_a_sigkilled_coordinator_leaves_each_agent_holding_on_its_own_deadman(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    obs.push("leader", [0.05])
    try:
        sw = Stopwatch().start()
        latest(run, "coordinator").proc.send_signal(signal.SIGKILL)
        t = sw.first(
            {
                "follower": lambda: "deadman" in obs.states["follower"].hold_reason,
                "leader": lambda: obs.states["leader"].holding and obs.states["leader"].goal_current_a == [0.0],
            },
            10,
        )
        assert None not in t.values(), (t, obs.states["follower"].hold_reason, obs.states["leader"].hold_reason)
        q_hold = obs.worlds["follower"].q_rad[0]
        time.sleep(0.5)  # the leader is pushed on: the follower must not follow
        drift = abs(obs.worlds["follower"].q_rad[0] - q_hold)
        assert drift < 0.02, f"the follower moved {drift:.3f} rad without a coordinator"
    finally:
        obs.push("leader", [0.0])
    run.start_coordinator()
    assert wait_for(lambda: engaged(run), 20), "teleop did not resume with a restarted coordinator"
    deadman_ms = run.rig.arm("follower").deadman_ms
    record(
        4,
        "the coordinator SIGKILLed (then restarted)",
        "each agent's own deadman holds the follower and frees the leader (gate closed)",
        f"follower holds {t['follower']:.0f} ms, leader gate closed {t['leader']:.0f} ms (deadman "
        f"{deadman_ms:.0f} ms); a restarted coordinator re-engages",
        True,
        follower_hold_ms=t["follower"],
        leader_closed_ms=t["leader"],
    )


def test_7_far_apart_at_restart_ramps_naming_the_joints(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    latest(run, "coordinator").stop()
    obs.push("leader", [0.15])  # the free leader moves away while nothing couples
    assert wait_for(lambda: obs.worlds["leader"].q_rad[0] - obs.worlds["follower"].q_rad[0] > 0.4, 10)
    obs.push("leader", [0.0])
    time.sleep(0.3)
    gap = obs.worlds["leader"].q_rad[0] - obs.worlds["follower"].q_rad[0]
    sw = Stopwatch().start()
    run.start_coordinator()
    ramping = sw.until(lambda: "ramping to the leader: joint1" in obs.states["follower"].hold_reason, 20)
    assert ramping is not None, obs.states["follower"].hold_reason
    done = sw.until(lambda: engaged(run), 20)
    assert done is not None
    speed = run.rig.arm("follower").ramp_speed_rad_s
    record(
        7,
        "leader and follower far apart at (re)start",
        f"refuse (start = 'refuse': hold, naming the joints) or ramp at {speed} rad/s (the shipped config)",
        f"{gap:.2f} rad apart: ramping (hold reason names joint1) from {ramping:.0f} ms, engaged after "
        f"{done / 1e3:.1f} s",
        True,
        gap_rad=gap,
        engage_s=done / 1e3,
    )


def test_8_commands_that_jump_or_leave_the_limits_are_clamped_and_the_sent_goal_is_published(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    arm = run.rig.arm("follower")
    joint = arm.bus.joints[0]
    step = min(arm.max_step_rad, arm.max_speed_rad_s / arm.rate_hz)  # the per-tick limit (agents/safety.py)
    latest(run, "coordinator").stop()
    imp = Impostor(run, "follower")
    try:
        q0 = obs.states["follower"].q_rad[0]
        # Another sender instance is taken once the coordinator has been silent for 1 s
        # (docs/protocol.md): engage at the present position first.
        t_end = time.monotonic() + wire.SENDER_SILENCE_S + 0.5
        while time.monotonic() < t_end:
            imp.send(q0)
            time.sleep(0.01)
        n0 = len(obs.history["follower"])
        t_end = time.monotonic() + 1.5
        while time.monotonic() < t_end:  # a jump far beyond the joint limit
            imp.send(joint.max_rad + 5.0)
            time.sleep(0.004)
        hist = obs.history["follower"][n0:]
        seen = [h.goal_position_rad[0] for h in hist]
        # Published goals of consecutive ticks (seq k and k + 1) differ by at most max_step_rad,
        # save a tick that enters a hold (a command late under load: the deadman): a follower holds
        # where it is measured, which is where a lagging arm is, not a step of the motor.
        steps = np.array(
            [
                abs(b.goal_position_rad[0] - a.goal_position_rad[0])
                for a, b in itertools.pairwise(hist)
                if b.seq == a.seq + 1 and not (b.holding and not a.holding)
            ]
        )
        assert max(seen) <= joint.max_rad + 1e-6, f"goal {max(seen)} beyond max_rad {joint.max_rad}"
        assert steps.size > 10 and steps.max() <= step + 1e-6, (
            f"goal jumped {steps.max():.3f} rad in one tick (limit {step:.4f} rad a tick)"
        )
        assert max(seen) >= joint.max_rad - 1e-3, f"the goal never reached the limit: {max(seen)}"
    finally:
        imp.close()
        run.start_coordinator()
    assert wait_for(lambda: engaged(run), 30), (
        obs.states["follower"].hold_reason,
        pair(run).reason,
        obs.worlds["follower"].q_rad,
        obs.worlds["leader"].q_rad,
    )
    record(
        8,
        "commands that jump or leave the joint limits",
        "clamped to the limits and to max_step_rad per tick; the goal actually sent is published",
        f"a jump to max + 5 rad: published goals rose by <= {steps.max():.3f} rad per tick and stopped at "
        f"max_rad {joint.max_rad:.2f}",
        True,
        max_published_step_rad=float(steps.max()),
    )


def test_12_loop_overruns_under_cpu_load_are_logged_never_burst_and_stale_state_is_never_used(run):
    import subprocess
    import sys

    obs = run.observer
    assert wait_for(lambda: engaged(run), 20), (obs.states["follower"].hold_reason, pair(run).reason)
    arm = run.rig.arm("follower")
    period_s = 1.0 / arm.rate_hz
    stale_ms = run.rig.coordinator.stale_ms
    n0 = len(obs.history["follower"])
    statuses = []
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            statuses.append(obs.status)
            time.sleep(0.01)
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    states = obs.history["follower"][n0:]
    stamps = np.array([s.stamp_ns for s in states]) / 1e9
    gaps = np.diff(stamps)
    rate = len(states) / 4.0
    # No bursts: never three ticks in a row closer than half a period (a loop catching up would).
    short = gaps < 0.5 * period_s
    bursts = int(np.sum(short[:-2] & short[1:-1] & short[2:])) if len(short) > 2 else 0
    out = "\n".join(latest(run, "follower").lines + latest(run, "leader").lines)
    late = "loop late by" in out
    # Stale state never used: whenever the pair was coupled, every state the coordinator had was fresh.
    used_stale = [
        s
        for s in statuses
        if s is not None and not s.pairs[0].gated_off and max(s.state_age_ms.values()) > 2 * stale_ms
    ]
    assert bursts == 0, f"{bursts} bursts of ticks closer than {period_s * 500:.1f} ms"
    assert rate >= 0.97 * arm.rate_hz or late, f"the loop ran at {rate:.0f} Hz but no overrun was logged"
    assert not used_stale, f"coupled with a state {max(used_stale[0].state_age_ms.values()):.0f} ms old"
    assert wait_for(lambda: engaged(run), 20)
    record(
        12,
        "loop overruns under CPU load (two busy processes for 4 s)",
        "overruns logged with their slack, no bursts to catch up, stale state never used (the pair gates off)",
        f"follower {rate:.0f} Hz of {arm.rate_hz:g} Hz, overrun logged: {'yes' if late else 'no (none)'}, "
        f"bursts {bursts}, gap p99 {np.percentile(gaps, 99) * 1e3:.1f} ms, coupled on stale state 0 times",
        True,
        rate_hz=rate,
        gap_p99_ms=float(np.percentile(gaps, 99) * 1e3),
    )
