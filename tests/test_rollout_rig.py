"""`igbt rollout` on the emulated xm430_pair: a scripted policy drives the follower through the
coordinator's policy source and the agents' safety (issue 19 part 2).

The rig is real processes over real Zenoh on loopback (tests/support/rig_runner.py, the emulated
buses as processes). The policy is a Python file written here; `igbt rollout` runs as a user runs
it. What the rig did is read from its own traffic: the follower's and the leader's states, the
coordinator's follower commands and statuses. No assertion is on a duration that load could
stretch: a figure that load can only make larger is checked from below, a speed from above with
the speeds' 99th percentile (the largest step is printed as a figure).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from rig_runner import RigRun, free_tcp_port

from agents import messages as wire
from server.launcher import wait_for

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "xm430_pair.toml"

pytestmark = [pytest.mark.slow, pytest.mark.system]

SINE = """
import math
AMP, HZ = {amp}, {hz}
STALL_AT, STALL_S = {stall_at}, {stall_s}
_stalled = []
def policy(obs):
    if STALL_S and obs.t_s >= STALL_AT and not _stalled:
        import time
        _stalled.append(1)
        time.sleep(STALL_S)  # a policy that hangs: the coordinator's deadman must hold the follower
    return [obs.start_q_rad[0] + AMP * math.sin(2 * math.pi * HZ * obs.t_s)]
"""

CONSTANT = """
def policy(obs):
    return [obs.start_q_rad[0] + {offset}]
"""


class Traffic:
    """Everything the test needs from the rig's keys, with arrival times."""

    def __init__(self, run: RigRun) -> None:
        s, name = run.observer.session, run.rig.name
        self.lock = threading.Lock()
        self.commands: list[wire.ArmCommand] = []
        self.statuses: list[tuple[float, wire.CoordinatorStatus]] = []
        self.actions: list[tuple[float, wire.PolicyAction]] = []
        dec_c = wire.WireDecoder(wire.ArmCommand)
        dec_s = wire.WireDecoder(wire.CoordinatorStatus)
        dec_p = wire.WireDecoder(wire.PolicyAction)

        def on_cmd(sample):
            m = dec_c.try_decode(sample.payload.to_bytes())
            if m is not None:
                with self.lock:
                    self.commands.append(m)

        def on_status(sample):
            m = dec_s.try_decode(sample.payload.to_bytes())
            if m is not None:
                with self.lock:
                    self.statuses.append((time.monotonic(), m))

        def on_action(sample):
            m = dec_p.try_decode(sample.payload.to_bytes())
            if m is not None:
                with self.lock:
                    self.actions.append((time.monotonic(), m))

        self.subs = [
            s.declare_subscriber(wire.key(name, "follower", "command"), on_cmd),
            s.declare_subscriber(wire.key(name, "coordinator", "status"), on_status),
            s.declare_subscriber(wire.key(name, "follower", "policy"), on_action),
        ]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()

    def pair(self) -> wire.PairStatus | None:
        with self.lock:
            return self.statuses[-1][1].pairs[0] if self.statuses else None


@pytest.fixture(scope="module")
def rig():
    with RigRun(CONFIG, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True, engage_timeout_s=60) as run:
        yield run


@pytest.fixture
def traffic(rig: RigRun):
    t = Traffic(rig)
    yield t
    t.close()
    # Every test leaves the pair in teleop, engaged, and the operator's hand off the arms.
    rig.observer.push("leader", [0.0])
    rig.observer.control(source="teleop")
    assert wait_for(lambda: _pair(rig).source == "teleop" and not _pair(rig).gated_off, 30), _pair(rig)


def _pair(run: RigRun) -> wire.PairStatus:
    assert run.observer.status is not None
    return run.observer.status.pairs[0]


def _rollout(run: RigRun, tmp: Path, policy: str, *args: str) -> subprocess.Popen[str]:
    path = tmp / "policy.py"
    path.write_text(policy)
    cmd = [sys.executable, "-m", "server.cli", "rollout", "--config", str(CONFIG), "--connect", run.endpoint]
    cmd += ["--policy", str(path), "--csv", str(tmp / "rollout.csv"), *args]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen[str], timeout: float = 120) -> dict:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"igbt rollout did not end within {timeout} s:\n{err[-3000:]}")
    assert proc.returncode == 0, f"igbt rollout exited {proc.returncode}:\n{out[-2000:]}\n{err[-3000:]}"
    return json.loads(out.strip().splitlines()[-1])


def _sent(tmp: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamp_s, target) of every action the rollout sent, from its --csv."""
    with (tmp / "rollout.csv").open() as f:
        rows = list(csv.DictReader(f))
    return np.array([int(r["stamp_ns"]) / 1e9 for r in rows]), np.array([float(r["target_joint1"]) for r in rows])


def _states(run: RigRun, arm: str, since_ns: int) -> list[wire.ArmState]:
    return [m for m in list(run.observer.history[arm]) if m.stamp_ns >= since_ns]


def _p99(x: np.ndarray) -> float:
    return float(np.percentile(x, 99)) if x.size else 0.0


def test_a_sine_policy_is_tracked_without_steps_and_the_leader_mirrors(rig: RigRun, traffic: Traffic, tmp_path: Path):
    amp, hz, rate = 0.4, 0.4, 20.0
    peak = amp * 2 * math.pi * hz  # rad/s
    t_start = time.time_ns()
    proc = _rollout(rig, tmp_path, SINE.format(amp=amp, hz=hz, stall_at=0, stall_s=0), "--rate-hz", str(rate))
    assert wait_for(lambda: (p := traffic.pair()) is not None and p.source == "policy", 60), traffic.pair()
    assert wait_for(lambda: "tracking" in getattr(traffic.pair(), "policy", ""), 30), traffic.pair()
    policy_status = traffic.pair()
    time.sleep(6.0)
    proc.send_signal(2)  # Ctrl+C: the rollout ends and hands back
    res = _finish(proc)
    assert res["handed_back"] and res["actions"] > 60, res
    assert policy_status is not None and policy_status.source == "policy"

    stamps, targets = _sent(tmp_path)
    lo, hi = stamps[0] + 1.5, stamps[-1] - 0.2  # after the start, before the handback
    window = [m for m in _states(rig, "follower", t_start) if lo <= m.stamp_ns / 1e9 <= hi]
    # A state older than the rig's stale_ms (50 ms: a loaded machine) holds the pair for a moment,
    # as in teleop; the figures below leave out the 0.5 s after each hold.
    holds = np.array([m.stamp_ns / 1e9 for m in window if m.holding])
    with traffic.lock:
        holds = np.concatenate([holds, [c.stamp_ns / 1e9 for c in traffic.commands if c.hold]])
        reasons = sorted({s.pairs[0].reason for t, s in traffic.statuses if s.pairs[0].reason})
    holds.sort()

    def clear(t: float) -> bool:
        i = np.searchsorted(holds, t, side="right")
        return i == 0 or t - holds[i - 1] > 0.5

    foll = [m for m in window if clear(m.stamp_ns / 1e9)]
    lead = [m for m in _states(rig, "leader", t_start) if lo <= m.stamp_ns / 1e9 <= hi]
    print(f"\n[figures] {len(window) - len(foll)} of {len(window)} follower states within 0.5 s of a hold {reasons}")
    assert len(foll) > 0.5 * len(window) and len(foll) > 200 and len(lead) > 200, reasons
    t_f = np.array([m.stamp_ns / 1e9 for m in foll])
    q_f = np.array([m.q_rad[0] for m in foll])
    # Tracking: the follower against the policy's targets, one policy period late and the servo's lag.
    errs = {}
    for lag in np.arange(0.0, 0.5, 0.01):
        errs[lag] = q_f - np.interp(t_f - lag, stamps, targets)
    best = min(errs, key=lambda k: float(np.sqrt(np.mean(errs[k] ** 2))))
    rms, worst = float(np.sqrt(np.mean(errs[best] ** 2))), float(np.max(np.abs(errs[best])))
    print(f"\n[figures] tracking: lag {best * 1e3:.0f} ms, rms {rms * 1e3:.1f} mrad, max {worst * 1e3:.1f} mrad")
    assert rms < 0.03 and worst < 0.1, (best, rms, worst)
    assert (np.max(q_f) - np.min(q_f)) > 1.5 * amp  # it moved: the sine, not a hold
    assert not any("deadman" in r for r in reasons), reasons  # no policy deadman while it runs

    # No steps at the agent's rate: the follower's goals (what its agent wrote each tick) move at the
    # policy's speed. A zero-order hold of 20 Hz targets would step 0.063 rad at once, clamped by the
    # coordinator and the agent to their 4 rad/s.
    g = np.array([m.goal_position_rad[0] for m in foll])
    same = np.diff(t_f) < 0.1  # successive states, not across a left-out stretch
    steps = np.abs(np.diff(g))[same]
    speed = steps / np.maximum(np.diff(t_f)[same], 1e-4)
    with traffic.lock:
        cmds = [c for c in traffic.commands if not c.hold and lo <= c.stamp_ns / 1e9 <= hi]
    cmds = [c for c in cmds if clear(c.stamp_ns / 1e9)]
    c_t = np.array([c.stamp_ns / 1e9 for c in cmds])
    c_same = np.diff(c_t) < 0.1
    c_speed = (np.abs(np.diff([c.goal_position_rad[0] for c in cmds])) / np.maximum(np.diff(c_t), 1e-4))[c_same]
    print(
        f"[figures] follower goal: largest step {steps.max() * 1e3:.2f} mrad/tick "
        f"(policy's peak {peak / 250 * 1e3:.2f} mrad per 4 ms tick, a 20 Hz hold {peak / rate * 1e3:.0f} mrad), "
        f"speed p90 {np.percentile(speed, 90):.2f} p99 {_p99(speed):.2f} rad/s; "
        f"coordinator commands p90 {np.percentile(c_speed, 90):.2f} "
        f"p99 {_p99(c_speed):.2f} rad/s (peak {peak:.2f})"
    )
    # A 20 Hz hold would move a quarter of the ticks at the 4 rad/s clamp (90th percentile 4 rad/s).
    assert float(np.percentile(speed, 90)) < 3.0 and float(np.percentile(c_speed, 90)) < 2.0 * peak
    assert np.all(steps <= 4.0 * np.diff(t_f)[same] + 4.0 / 250 + 1e-6)  # never beyond the agent's own clamp

    # The leader mirrors the follower under a low current limit (the gate), so the operator feels it.
    t_l = np.array([m.stamp_ns / 1e9 for m in lead])
    q_l = np.interp(t_f, t_l, [m.q_rad[0] for m in lead])
    mirror = float(np.sqrt(np.mean((q_l - q_f) ** 2)))
    limit = max(m.goal_current_a[0] for m in lead if not m.holding)
    print(f"[figures] leader mirror: rms {mirror * 1e3:.1f} mrad, its current limit {limit:.3f} A")
    assert mirror < 0.1
    assert 0.0 < limit < 0.2 * 3.3  # a sixth of the XM430's 3.2 A limit, not the law's full one
    assert all(m.servo == ["position"] for m in lead)
    assert policy_status.gate_a[0] == pytest.approx(limit, rel=1e-3)


def test_the_policy_deadman_holds_the_follower_and_the_policy_resumes(rig: RigRun, traffic: Traffic, tmp_path: Path):
    t_start = time.time_ns()
    proc = _rollout(
        rig, tmp_path, SINE.format(amp=0.3, hz=0.2, stall_at=2.0, stall_s=2.5), "--rate-hz", "20", "--duration-s", "8"
    )
    assert wait_for(lambda: "tracking" in getattr(traffic.pair(), "policy", ""), 60), traffic.pair()
    assert wait_for(lambda: "deadman" in getattr(traffic.pair(), "policy", ""), 60), traffic.pair()
    t_seen = time.monotonic()
    held = traffic.pair()
    assert held is not None and "policy deadman" in held.reason, held
    with traffic.lock:
        last_action = max(t for t, _ in traffic.actions)
        first_deadman = min(t for t, s in traffic.statuses if "deadman" in s.pairs[0].policy and t >= last_action)
    print(
        f"\n[figures] policy deadman: status said so {(first_deadman - last_action) * 1e3:.0f} ms after the last action"
    )
    assert first_deadman - last_action >= 0.25 - 0.05  # the deadman's 0.25 s, never earlier (statuses at 50 Hz)
    # The follower's agent holds where it is (the product's hold), told so by the coordinator.
    assert wait_for(lambda: rig.observer.states["follower"].holding, 10)
    assert "coordinator" in rig.observer.states["follower"].hold_reason
    q0 = rig.observer.states["follower"].q_rad[0]
    time.sleep(0.5)
    if "deadman" in getattr(traffic.pair(), "policy", ""):  # still stalled: it must not have moved
        assert abs(rig.observer.states["follower"].q_rad[0] - q0) < 0.02
    # The policy comes back: through the start-pose guard it tracks again, and the rollout ends.
    assert wait_for(lambda: "tracking" in getattr(traffic.pair(), "policy", ""), 60), traffic.pair()
    assert time.monotonic() > t_seen
    res = _finish(proc)
    assert res["ended"] == "duration" and res["handed_back"], res
    assert any(not m.holding for m in _states(rig, "follower", t_start)[-200:])


def test_a_far_first_target_ramps_at_the_followers_ramp_speed(rig: RigRun, traffic: Traffic, tmp_path: Path):
    q0 = rig.observer.states["follower"].q_rad[0]
    sign = -1.0 if q0 > -1.0 else 1.0  # 1 rad toward the middle (the obstacle is at +0.8)
    t_start = time.time_ns()
    proc = _rollout(rig, tmp_path, CONSTANT.format(offset=sign * 1.0), "--rate-hz", "20", "--duration-s", "6")
    assert wait_for(lambda: "ramping" in getattr(traffic.pair(), "policy", ""), 60), traffic.pair()
    res = _finish(proc)
    assert res["actions"] > 40
    foll = _states(rig, "follower", t_start)
    q = sign * (np.array([m.q_rad[0] for m in foll]) - q0)  # the way travelled toward the target
    t = np.array([m.stamp_ns / 1e9 for m in foll])
    assert np.max(q) > 0.95, "the follower never reached the policy's target"
    # 0.9 rad of the way at the ramp's 0.5 rad/s takes 1.8 s; load can only make it longer.
    t_go = t[np.argmax(q > 0.05)]
    t_far = t[np.argmax(q > 0.95)]
    print(f"\n[figures] start-pose ramp: 0.9 rad in {t_far - t_go:.2f} s (0.5 rad/s: 1.80 s)")
    assert t_far - t_go > 0.9 / 0.5 * 0.85


def test_a_first_target_beyond_max_ramp_rad_is_refused(rig: RigRun, traffic: Traffic, tmp_path: Path):
    q0 = rig.observer.states["follower"].q_rad[0]
    offset = 1.7 if q0 < -0.9 else -1.7  # within the joint limits (+-2.5), beyond max_ramp_rad (1.5)
    proc = _rollout(rig, tmp_path, CONSTANT.format(offset=offset), "--rate-hz", "20", "--duration-s", "3")
    assert wait_for(lambda: "refused" in getattr(traffic.pair(), "reason", ""), 60), traffic.pair()
    reason = traffic.pair().reason  # type: ignore[union-attr]
    _finish(proc)
    assert "max_ramp_rad" in reason and "joint1" in reason, reason
    assert rig.observer.status is not None and rig.observer.status.rejected.get("PolicyAction.start_refused", 0) > 0
    moved = [abs(m.q_rad[0] - q0) for m in list(rig.observer.history["follower"])[-500:]]
    assert max(moved) < 0.03, max(moved)


def _raw_action(**fields) -> bytes:
    """A PolicyAction as any client could send it: a MessagePack map, checks left to the receiver."""
    msg = {
        "schema": wire.SCHEMA_VERSION,
        "instance": 77,
        "arm": "follower",
        "goal_position_rad": [0.0],
        "rate_hz": 20.0,
    }
    msg.update(fields)
    return msgspec.msgpack.encode(msg)


def test_hostile_policy_actions_are_rejected_counted_and_never_move_the_arm(rig: RigRun, traffic: Traffic):
    obs = rig.observer
    key = wire.key(rig.rig.name, "follower", "policy")
    q0 = obs.states["follower"].q_rad[0]
    seq = iter(range(1, 10_000))

    def put(**fields):
        fields.setdefault("stamp_ns", time.time_ns())
        obs.session.put(key, _raw_action(seq=next(seq), **fields))

    def rejected(reason: str) -> int:
        assert obs.status is not None
        return obs.status.rejected.get(f"PolicyAction.{reason}", 0)

    # In teleop source a well-formed action is refused: the leader drives the follower.
    before = rejected("not_policy_source")
    for _ in range(5):
        put(goal_position_rad=[q0 - 0.5])
        time.sleep(0.02)
    assert wait_for(lambda: rejected("not_policy_source") >= before + 5, 10)
    obs.control(source="policy", pair="pair")
    assert wait_for(lambda: _pair(rig).source == "policy", 10)
    counts0 = {r: rejected(r) for r in ("invalid", "joint_count", "late", "future", "wrong_arm", "out_of_order")}
    put(goal_position_rad=[float("nan")])
    put(goal_position_rad=[float("inf")])
    put(goal_position_rad=[1e300])
    put(goal_position_rad=[0.0, 0.0])
    put(goal_position_rad=[])
    put(stamp_ns=time.time_ns() - 2 * 10**9, goal_position_rad=[q0 - 0.5])
    put(stamp_ns=time.time_ns() + 5 * 10**9, goal_position_rad=[q0 - 0.5])
    put(arm="leader", goal_position_rad=[q0 - 0.5])
    put(rate_hz=float("nan"))
    obs.session.put(key, _raw_action(seq=1, stamp_ns=time.time_ns(), goal_position_rad=[q0 - 0.5]))  # replayed seq
    want = {"invalid": 4, "joint_count": 2, "late": 1, "future": 1, "wrong_arm": 1}
    assert wait_for(lambda: all(rejected(r) - counts0[r] >= n for r, n in want.items()), 10), {
        r: rejected(r) - counts0[r] for r in counts0
    }
    assert rejected("out_of_order") > counts0["out_of_order"]
    time.sleep(0.5)
    # None of it moved the follower: it still holds, waiting for a usable first action.
    assert "first action" in _pair(rig).reason, _pair(rig)
    assert obs.states["follower"].holding
    assert max(abs(m.q_rad[0] - q0) for m in list(obs.history["follower"])[-100:]) < 0.02
