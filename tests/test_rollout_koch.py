"""`igbt rollout` on the emulated Koch (6 + 6 joints, gravity on the shoulder and elbow): a scripted
policy swings the shoulder pan and holds the rest, through the coordinator's policy source.

The leader mirrors under its low limit plus its own gravity (a Koch leader sagged under the bare
low limit, and its lag tripped the current takeover before the gap and gravity were part of it).
Real processes, real Zenoh on loopback, the emulated buses as processes.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rig_runner import RigRun, free_tcp_port

from server.launcher import wait_for

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "koch.toml"

pytestmark = [pytest.mark.slow, pytest.mark.system]

PAN = """
import math
def policy(obs):
    q = [float(v) for v in obs.start_q_rad]
    q[0] += 0.3 * math.sin(2 * math.pi * 0.3 * obs.t_s)
    return q
"""


def test_a_koch_follower_tracks_a_policy_and_the_leader_mirrors_without_a_false_takeover(tmp_path: Path) -> None:
    (tmp_path / "pan.py").write_text(PAN)
    with RigRun(CONFIG, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True, engage_timeout_s=90) as rig:
        obs = rig.observer
        t_start = time.time_ns()
        cmd = [sys.executable, "-m", "server.cli", "rollout", "--config", str(CONFIG), "--connect", rig.endpoint]
        cmd += ["--policy", str(tmp_path / "pan.py"), "--rate-hz", "20", "--duration-s", "8"]
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        seen = []
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if obs.status is not None:
                seen.append(obs.status.pairs[0])
            time.sleep(0.02)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 0, err[-3000:]
        res = json.loads(out.strip().splitlines()[-1])
        assert res["takeovers"] == 0 and res["handed_back"] and res["actions"] > 100, (
            res,
            [p.takeover for p in seen if p.takeover][:1],
        )
        assert any("tracking" in p.policy for p in seen)
        assert not any(p.intervention for p in seen), [p.takeover for p in seen if p.takeover][:1]
        foll = [m for m in list(obs.history["follower"]) if m.stamp_ns > t_start]
        lead = [m for m in list(obs.history["leader"]) if m.stamp_ns > t_start]
        assert wait_for(lambda: obs.status is not None and obs.status.pairs[0].source == "teleop", 30)
    policy_on = [m for m in foll if not m.holding]
    assert len(policy_on) > 0.5 * len(foll)
    q = np.array([m.q_rad for m in policy_on])
    pan = q[:, 0]
    assert np.ptp(pan) > 0.4, np.ptp(pan)  # it swung with the 0.3 rad sine
    # The policy held the other joints: their goals stayed; the servos' own compliance (gravity, the
    # pan's swing) moves them a little.
    # (after the start: the first target is the measured pose, which gravity sags below the goal it had)
    t0 = policy_on[0].stamp_ns + 1_500_000_000
    goals = np.array([m.goal_position_rad for m in policy_on if m.stamp_ns > t0])
    goal_drift = np.max(np.abs(goals[:, 1:] - goals[0, 1:]), axis=0)
    drift = np.max(np.abs(q[:, 1:] - q[0, 1:]), axis=0)
    print(
        f"\n[figures] koch: pan swing {np.ptp(pan):.2f} rad, other joints' goal drift "
        f"{np.round(goal_drift, 3).tolist()} rad, position drift {np.round(drift, 3).tolist()} rad"
    )
    assert np.all(goal_drift < 0.03) and np.all(drift < 0.3), (goal_drift, drift)
    t_f = np.array([m.stamp_ns for m in policy_on]) / 1e9
    t_l = np.array([m.stamp_ns for m in lead]) / 1e9
    mirror = np.interp(t_f, t_l, [m.q_rad[0] for m in lead]) - pan
    print(f"[figures] koch leader pan mirror: rms {np.sqrt(np.mean(mirror**2)) * 1e3:.0f} mrad")
    assert float(np.sqrt(np.mean(mirror**2))) < 0.15
