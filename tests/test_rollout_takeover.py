"""Takeover and hand-back during `igbt rollout` on the emulated xm430_pair (issue 19 part 3).

While a scripted policy drives the follower, the emulated operator's hand grips the leader and
holds it away from where the policy moves it: the leader's current rises above the coordinator's
threshold and the pair goes to teleop, marked as an intervention, without a jump of the follower.
The policy goes on being called; its actions are kept beside the executed ones. `p` on the
rollout's stdin hands back to the policy, again without a jump. A takeover request (what a UI
button or key sends, ControlRequest.takeover) does the same. Real processes, real Zenoh on loopback.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rig_runner import RigRun, free_tcp_port
from test_rollout_rig import SINE, Traffic

from agents import messages as wire
from server.launcher import wait_for

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "xm430_pair.toml"
RAMP = 0.5  # the follower's ramp_speed_rad_s (configs/xm430_pair.toml: the default)

pytestmark = [pytest.mark.slow, pytest.mark.system]


@pytest.fixture(scope="module")
def rig():
    with RigRun(CONFIG, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True, engage_timeout_s=60) as run:
        yield run


def _pair(traffic: Traffic) -> wire.PairStatus | None:
    return traffic.pair()


def _first_status_ns(traffic: Traffic, pred, after_ns: int = 0) -> int:
    with traffic.lock:
        return next(s.stamp_ns for _, s in traffic.statuses if s.stamp_ns > after_ns and pred(s.pairs[0]))


def _largest_excess(run: RigRun, t0_ns: int, t1_ns: int, speed_rad_s: float = RAMP) -> float:
    """Over the follower's states stamped in [t0, t1]: the largest goal change between any two of
    them beyond what the ramp speed allows in the time between them (<= 0 when the goal never moved
    faster than the ramp; a jump, even one the agent's 4 rad/s clamp spreads over ticks, shows)."""
    st = [m for m in list(run.observer.history["follower"]) if t0_ns <= m.stamp_ns <= t1_ns]
    t = np.array([m.stamp_ns / 1e9 for m in st])
    g = np.array([m.goal_position_rad[0] for m in st])
    assert len(st) > 20
    dg = np.abs(g[None, :] - g[:, None])
    dt = np.abs(t[None, :] - t[:, None])
    ex = dg - speed_rad_s * dt
    return float(np.max(ex))


def _largest_step(run: RigRun, t0_ns: int, t1_ns: int) -> float:
    st = [m for m in list(run.observer.history["follower"]) if t0_ns <= m.stamp_ns <= t1_ns]
    return float(np.max(np.abs(np.diff([m.goal_position_rad[0] for m in st]))))


@pytest.fixture(scope="module")
def scenario(rig: RigRun, tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("takeover")
    traffic = Traffic(rig)
    obs = rig.observer
    (tmp / "policy.py").write_text(SINE.format(amp=0.2, hz=0.2, stall_at=0, stall_s=0))
    cmd = [sys.executable, "-m", "server.cli", "rollout", "--config", str(CONFIG), "--connect", rig.endpoint]
    cmd += ["--policy", str(tmp / "policy.py"), "--rate-hz", "20", "--keys", "--csv", str(tmp / "r.csv")]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    out: dict = {}
    try:
        assert wait_for(lambda: "tracking" in getattr(_pair(traffic), "policy", ""), 60), _pair(traffic)
        time.sleep(1.0)
        rejected_before = obs.status.rejected.get("PolicyAction.not_policy_source", 0) if obs.status else 0
        # The operator's hand grips the leader 0.3 rad away from where the policy has it.
        q_l = obs.states["leader"].q_rad[0]
        obs.push(
            "leader",
            [0.0],
            hold_q_rad=[q_l - 0.3],
            stiffness_n_m_per_rad=[5.0],
            damping_n_m_s_per_rad=[0.05],
            max_torque_n_m=[1.0],
        )
        assert wait_for(lambda: getattr(_pair(traffic), "intervention", False), 30), _pair(traffic)
        out["takeover_status"] = _pair(traffic)
        out["t_take_ns"] = _first_status_ns(traffic, lambda p: p.intervention)
        # Teleop under the law: the follower comes to the held leader (at the ramp speed first).
        assert wait_for(
            lambda: (
                abs(obs.states["follower"].q_rad[0] - obs.states["leader"].q_rad[0]) < 0.05
                and abs(obs.states["leader"].q_rad[0] - (q_l - 0.3)) < 0.1
            ),
            30,
        ), (obs.states["follower"].q_rad, obs.states["leader"].q_rad)
        time.sleep(1.0)
        out["during"] = _pair(traffic)
        out["rejected_during"] = obs.status.rejected.get("PolicyAction.not_policy_source", 0) - rejected_before  # type: ignore[union-attr]
        obs.push("leader", [0.0])  # the hand lets go
        time.sleep(0.5)
        assert proc.stdin is not None
        proc.stdin.write("p\n")
        proc.stdin.flush()
        assert wait_for(lambda: (p := _pair(traffic)) is not None and p.source == "policy" and not p.intervention, 30)
        out["t_back_ns"] = _first_status_ns(
            traffic, lambda p: p.source == "policy" and not p.intervention, out["t_take_ns"]
        )
        assert wait_for(lambda: "tracking" in getattr(_pair(traffic), "policy", ""), 60), _pair(traffic)
        out["t_tracking_ns"] = time.time_ns()
        # A takeover request, as the UI's button or a key sends it, while the hand holds the leader
        # still (current detection off) and the policy has moved the follower away from it: the
        # follower must ramp to the leader, not jump.
        obs.control(pair="pair", takeover_current_a=[0.0])
        q_l = obs.states["leader"].q_rad[0]
        obs.push(
            "leader",
            [0.0],
            hold_q_rad=[q_l],
            stiffness_n_m_per_rad=[5.0],
            damping_n_m_s_per_rad=[0.05],
            max_torque_n_m=[1.0],
        )
        assert wait_for(lambda: abs(obs.states["follower"].q_rad[0] - obs.states["leader"].q_rad[0]) > 0.12, 30)
        out["gap_at_request"] = obs.states["follower"].q_rad[0] - obs.states["leader"].q_rad[0]
        obs.control(pair="pair", takeover=True)
        assert wait_for(lambda: getattr(_pair(traffic), "intervention", False), 30), _pair(traffic)
        out["request_status"] = _pair(traffic)
        out["t_request_ns"] = _first_status_ns(traffic, lambda p: p.intervention, out["t_tracking_ns"])
        assert wait_for(lambda: abs(obs.states["follower"].q_rad[0] - obs.states["leader"].q_rad[0]) < 0.03, 30), (
            "the follower never came to the held leader"
        )
        obs.push("leader", [0.0])
        time.sleep(1.0)
        obs.control(pair="pair", source="policy")
        assert wait_for(lambda: not getattr(_pair(traffic), "intervention", True), 30), _pair(traffic)
        time.sleep(1.0)
        proc.send_signal(2)
        stdout, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 0, stderr[-3000:]
        out["result"] = json.loads(stdout.strip().splitlines()[-1])
        with (tmp / "r.csv").open() as f:
            out["rows"] = list(csv.DictReader(f))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        obs.push("leader", [0.0])
        obs.control(source="teleop")
        traffic.close()
    return out


def test_pushing_the_leader_against_the_policy_takes_over(scenario: dict) -> None:
    st = scenario["takeover_status"]
    assert st.source == "teleop" and st.intervention
    assert "moved the leader against the policy" in st.takeover and "joint1" in st.takeover, st.takeover
    assert scenario["during"].intervention and scenario["during"].policy_action_rad  # the policy's action kept
    assert scenario["rejected_during"] == 0  # its actions are not rejects while the operator has it


def test_a_takeover_far_from_the_leader_ramps_the_follower_without_a_jump(rig: RigRun, scenario: dict) -> None:
    req = scenario["t_request_ns"]
    gap = scenario["gap_at_request"]
    excess = _largest_excess(rig, req - 100_000_000, req + 500_000_000)
    print(
        f"\n[figures] takeover {abs(gap):.2f} rad from the leader: largest follower goal change beyond the "
        f"0.5 rad/s ramp {excess * 1e3:.1f} mrad (a jump would be {abs(gap) * 1e3:.0f})"
    )
    assert abs(gap) > 0.1 and excess < 0.04


def test_takeover_by_the_leader_and_handback_keep_the_follower_continuous(rig: RigRun, scenario: dict) -> None:
    take, back = scenario["t_take_ns"], scenario["t_back_ns"]
    at_take = _largest_step(rig, take - 200_000_000, take + 500_000_000)
    at_back = _largest_step(rig, back - 200_000_000, back + 500_000_000)
    print(
        f"\n[figures] largest follower goal step per tick: takeover {at_take * 1e3:.1f} mrad, hand-back "
        f"{at_back * 1e3:.1f} mrad (the agent's clamp 16 mrad)"
    )
    # Teleop follows the leader the hand moves; the hand-back tracks the policy within
    # start_tolerance_rad (0.15) over one 50 ms period: continuous, a few mrad a tick, no 0.3 rad jump.
    assert at_take < 0.033 and at_back < 0.033  # two ticks of the clamp: an observed state may be lost


def test_the_rollout_records_policy_and_human_frames(scenario: dict) -> None:
    res = scenario["result"]
    assert res["takeovers"] == 2 and res["handbacks"] == 2 and res["intervention_actions"] > 20, res
    rows = scenario["rows"]
    human = [r for r in rows if r["intervention"] == "1"]
    policy = [r for r in rows if r["intervention"] == "0"]
    assert human and policy
    # Beside the executed goal (the follower under the operator) stands the policy's own action.
    gap = np.mean([abs(float(r["target_joint1"]) - float(r["executed_joint1"])) for r in human[5:40]])
    assert gap > 0.1, gap


def test_a_takeover_request_takes_over_and_source_policy_hands_back(scenario: dict) -> None:
    st = scenario["request_status"]
    assert st.intervention and st.source == "teleop" and "takeover request" in st.takeover
