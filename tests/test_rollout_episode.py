"""`igbt rollout --episode` on the emulated xm430_pair (issue 19 part 4a): a scripted policy
replays a recorded episode (written by the product's DatasetWriter: a sine on the joint), the
follower tracks it, a takeover requested mid-episode switches to teleop without a jump, the
hand-back resumes the episode where its clock is, and the rollout ends with the episode.
Real processes, real Zenoh on loopback, the emulated buses as processes."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from replay_data import sine_q, write_dataset
from rig_runner import RigRun, free_tcp_port
from test_rollout_rig import Traffic
from test_rollout_takeover import _first_status_ns, _largest_excess, _largest_step

from server.launcher import wait_for
from server.rollout_episode import EpisodePolicy, parse_spec

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "xm430_pair.toml"
EPISODE_S = 9.0

pytestmark = [pytest.mark.slow, pytest.mark.system]


def test_the_episode_policy_is_the_recorded_goal_in_time() -> None:
    pol = EpisodePolicy(np.array([10.0, 10.5, 11.0]), np.array([[0.0, 1.0], [0.5, 1.0], [0.0, 2.0]]))

    class Obs:
        t_s = 0.25

    assert pol(Obs()) == [0.25, 1.0] and pol.duration_s == 1.0
    Obs.t_s = 1.01
    assert pol(Obs()) is None  # after the last frame: the rollout ends
    assert parse_spec("/data/set:3") == (Path("/data/set"), 3) and parse_spec("/data/set") == (Path("/data/set"), 0)
    assert parse_spec("C:/data") == (Path("C:/data"), 0)


def test_replay_takeover_and_handback_on_the_emulated_pair(tmp_path: Path) -> None:
    ds = write_dataset(tmp_path / "ds", EPISODE_S, camera=False)  # action: the sine
    with RigRun(CONFIG, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True, engage_timeout_s=60) as rig:
        traffic = Traffic(rig)
        obs = rig.observer
        cmd = [sys.executable, "-m", "server.cli", "rollout", "--config", str(CONFIG), "--connect", rig.endpoint]
        cmd += ["--episode", f"{ds}:0", "--rate-hz", "30", "--keys", "--csv", str(tmp_path / "r.csv")]
        proc = subprocess.Popen(
            cmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            assert wait_for(lambda: "tracking" in getattr(traffic.pair(), "policy", ""), 60), traffic.pair()
            t_tracking = time.time_ns()
            time.sleep(2.0)
            obs.control(pair="pair", takeover=True)  # what the UI's button or `t` sends
            assert wait_for(lambda: getattr(traffic.pair(), "intervention", False), 30), traffic.pair()
            t_take = _first_status_ns(traffic, lambda p: p.intervention, t_tracking)
            time.sleep(1.5)
            assert proc.stdin is not None
            proc.stdin.write("p\n")
            proc.stdin.flush()
            assert wait_for(
                lambda: (p := traffic.pair()) is not None and p.source == "policy" and not p.intervention, 30
            )
            t_back = _first_status_ns(traffic, lambda p: p.source == "policy" and not p.intervention, t_take)
            stdout, stderr = proc.communicate(timeout=60)  # the episode ends the rollout
            assert proc.returncode == 0, stderr[-3000:]
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
            traffic.close()
        res = json.loads(stdout.strip().splitlines()[-1])
        # No jump: the goal never changes faster than the episode itself moves (its sine peaks at
        # 0.88 rad/s) or the 0.5 rad/s ramp, whichever is faster; a jump the agent's 4 rad/s clamp
        # spreads over ticks still shows.
        at_take = _largest_excess(rig, t_take - 100_000_000, t_take + 600_000_000, speed_rad_s=1.0)
        at_back = _largest_excess(rig, t_back - 100_000_000, t_back + 600_000_000, speed_rad_s=1.0)
        step_take = _largest_step(rig, t_take - 100_000_000, t_take + 600_000_000)
        step_back = _largest_step(rig, t_back - 100_000_000, t_back + 600_000_000)
    assert res["ended"] == "the policy returned None" and res["takeovers"] == 1 and res["handbacks"] == 1, res
    assert EPISODE_S - 0.5 < res["duration_s"] < EPISODE_S + 2.0, res
    with (tmp_path / "r.csv").open() as f:
        rows = list(csv.DictReader(f))
    flags = [r["intervention"] for r in rows]
    first_human = flags.index("1")
    assert "0" in flags[first_human:], "the policy never resumed after the hand-back"
    # Before the takeover the follower retraced the recording: its goals are the episode's, one
    # policy period late through the coordinator's interpolation, plus the path's restarts after
    # the holds a loaded machine causes (the median is robust to those).
    t = np.array([float(r["t_s"]) for r in rows[:first_human]])
    executed = np.array([float(r["executed_joint1"]) for r in rows[:first_human]])
    settled = t > 1.0
    errors = {lag: float(np.median(np.abs(executed - sine_q(t - lag))[settled])) for lag in np.arange(0.0, 0.21, 0.033)}
    lag = min(errors, key=errors.__getitem__)
    print(
        f"\n[figures] episode replay: follower goal vs recording, median error {errors[lag] * 1e3:.0f} mrad at a lag "
        f"of {lag * 1e3:.0f} ms ({errors[0.0] * 1e3:.0f} mrad at none); largest goal change beyond 1 rad/s at the "
        f"takeover {at_take * 1e3:.1f} mrad, at the hand-back {at_back * 1e3:.1f} mrad; largest step per tick "
        f"{step_take * 1e3:.1f} / {step_back * 1e3:.1f} mrad"
    )
    assert settled.sum() > 10 and errors[lag] < 0.05, errors
    # The takeover ramps the follower's goal to the leader's from where it is; the hand-back (and
    # the path after any hold) starts from the follower's pose and goes at full speed only within
    # start_tolerance_rad (0.15, the agent's own engage tolerance), ramping beyond it. Under two
    # CPU hogs the hand-back measured 45 mrad beyond 1 rad/s, quiet 0-1 mrad.
    assert at_take < 0.04 and at_back < 0.15
