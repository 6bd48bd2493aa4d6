"""LeRobot 0.4.4's policy path through the plugin: igbt_follower with drive=policy (issue 19 part 2).

LeRobot's policy loop (lerobot-record --policy.path) calls ``robot.get_observation()``, runs the
policy and calls ``robot.send_action(action)``. The script below does exactly that with LeRobot's
own factory and plugin discovery, in .venv-lerobot, on the emulated xm430_pair rig (real processes,
real Zenoh on loopback, the emulated buses as processes): a scripted sine as the policy, plus the
inputs a broken policy gives (out of range, NaN, a missing joint) and a policy that stops.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from rig_runner import RigRun, free_tcp_port

from server.launcher import wait_for

ROOT = Path(__file__).resolve().parents[1]
LEROBOT_PY = ROOT / ".venv-lerobot" / "bin" / "python"
CONFIG = ROOT / "configs" / "xm430_pair.toml"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.system,
    pytest.mark.skipif(
        not LEROBOT_PY.exists(),
        reason=f"{LEROBOT_PY} is missing: `make test` builds .venv-lerobot (or `make lerobot-venv`)",
    ),
]

POLICY_LOOP = r"""
import json, math, sys, time
from pathlib import Path
from lerobot.robots import RobotConfig, make_robot_from_config
from lerobot.utils.import_utils import register_third_party_plugins

register_third_party_plugins()
rig_config, endpoint, cal = sys.argv[1], sys.argv[2], Path(sys.argv[3])
make = RobotConfig.get_choice_class("igbt_follower")
robot = make_robot_from_config(
    make(rig_config=rig_config, endpoint=endpoint, calibration_dir=cal, connect_timeout_s=60.0,
         drive="policy", policy_rate_hz=30.0, dagger_features=True)
)
out = {}
robot.connect()
try:
    out["source_after_connect"] = robot.client.sources()
    q0 = robot.get_observation()["joint1.pos"]
    out["q0"] = q0
    # A first target far outside the joint limits: clamped on the way out, refused by the start guard.
    out["far_sent"] = robot.send_action({"joint1.pos": 9.0})
    time.sleep(0.3)
    out["far_status"] = robot.client.status(1.0).pairs[0].reason
    out["far_q"] = robot.get_observation()["joint1.pos"]
    errors = []
    for bad in ({"joint1.pos": float("nan")}, {"joint1.pos": float("inf")}, {}):
        try:
            robot.send_action(bad)
            errors.append("")
        except ValueError as exc:
            errors.append(str(exc))
    out["errors"] = errors
    # The policy loop: observation -> policy (a sine about the start) -> send_action, at 30 Hz.
    loop = []
    t0 = time.monotonic()
    while (t := time.monotonic() - t0) < 6.0:
        obs = robot.get_observation()
        target = q0 + 0.3 * math.sin(2 * math.pi * 0.4 * t)
        sent = robot.send_action({"joint1.pos": target})
        loop.append([t, obs["joint1.pos"], sent["joint1.pos"], obs["joint1.gate"]])
        time.sleep(max(0.0, t0 + (len(loop)) / 30.0 - time.monotonic()))
    out["loop"] = loop
    out["policy_status"] = robot.client.status(1.0).pairs[0].policy
    out["features"] = sorted(robot.observation_features)
    out["obs_keys"] = sorted(robot.get_observation())
    out["intervention_before"] = robot.get_observation()["intervention"]
    # The operator takes over (a UI button or key sends this request) and hands back.
    robot.client.control(pair="pair", takeover=True)
    deadline = time.monotonic() + 10.0
    while robot.get_observation()["intervention"] != 1.0 and time.monotonic() < deadline:
        robot.send_action({"joint1.pos": q0})  # the policy goes on; nothing it sends drives now
        time.sleep(1 / 30)
    out["intervention_during"] = robot.get_observation()["intervention"]
    robot.client.control(pair="pair", source="policy")
    deadline = time.monotonic() + 10.0
    while robot.get_observation()["intervention"] != 0.0 and time.monotonic() < deadline:
        time.sleep(1 / 30)
    out["intervention_after"] = robot.get_observation()["intervention"]
    t1 = time.monotonic()
    while time.monotonic() - t1 < 1.0:
        robot.send_action({"joint1.pos": robot.get_observation()["joint1.pos"]})
        time.sleep(1 / 30)
    # The policy stops (a crashed model, a stuck loop): the coordinator's deadman holds the follower.
    t_stop = time.monotonic()
    deadman = ""
    while time.monotonic() - t_stop < 10.0 and "deadman" not in deadman:
        deadman = robot.client.status(1.0).pairs[0].policy
        time.sleep(0.01)
    out["deadman"] = deadman
    out["deadman_after_s"] = time.monotonic() - t_stop
    time.sleep(0.3)
    out["held"] = robot.client.state("follower", 1.0).holding
finally:
    robot.disconnect()
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def rig():
    with RigRun(CONFIG, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True, engage_timeout_s=60) as run:
        yield run


@pytest.fixture(scope="module")
def loop(rig: RigRun, tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("lerobot-policy")
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf"), "HF_LEROBOT_HOME": str(tmp / "lr")}
    cmd = [str(LEROBOT_PY), "-c", POLICY_LOOP, str(CONFIG), rig.endpoint, str(tmp / "cal")]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, cwd=tmp, check=False)
    assert proc.returncode == 0, f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_connect_switches_the_pair_to_the_policy_source(loop: dict) -> None:
    assert loop["source_after_connect"] == {"pair": "policy"}


def test_send_action_clamps_and_a_far_first_target_is_refused(loop: dict) -> None:
    assert loop["far_sent"] == {"joint1.pos": 2.5}  # the follower's joint limit, not 9 rad
    assert "refused" in loop["far_status"] and "joint1" in loop["far_status"], loop["far_status"]
    assert abs(loop["far_q"] - loop["q0"]) < 0.03


def test_send_action_refuses_non_finite_and_missing_joints(loop: dict) -> None:
    nan, inf, missing = loop["errors"]
    assert "not a finite angle" in nan and "not a finite angle" in inf
    assert "has no 'joint1.pos'" in missing


def test_the_follower_tracks_the_policy_and_the_leader_feels_a_low_gate(loop: dict) -> None:
    data = np.array(loop["loop"])
    t, q, sent, gate = data[:, 0], data[:, 1], data[:, 2], data[:, 3]
    keep = t > 1.5  # after the start
    errs = {lag: q[keep] - np.interp(t[keep] - lag, t, sent) for lag in np.arange(0.0, 0.5, 0.01)}
    best = min(errs, key=lambda k: float(np.sqrt(np.mean(errs[k] ** 2))))
    rms = float(np.sqrt(np.mean(errs[best] ** 2)))
    print(f"\n[figures] plugin policy loop at 30 Hz: lag {best * 1e3:.0f} ms, rms {rms * 1e3:.1f} mrad")
    assert rms < 0.08, (best, rms)  # 2-30 mrad measured, by the load
    assert np.ptp(q[keep]) > 0.4  # it moved with the 0.3 rad sine
    assert "tracking" in loop["policy_status"], loop["policy_status"]
    assert 0.0 < np.max(gate) < 0.2 * 3.3  # the leader's low current limit, shown as the gate


def test_policy_observations_mark_interventions_and_the_executed_goal(loop: dict) -> None:
    assert {"intervention", "joint1.executed"} <= set(loop["features"]) == set(loop["obs_keys"])
    assert loop["intervention_before"] == 0.0
    assert loop["intervention_during"] == 1.0
    assert loop["intervention_after"] == 0.0


def test_a_policy_that_stops_is_held_by_the_deadman(loop: dict) -> None:
    assert "deadman" in loop["deadman"], loop["deadman"]
    assert loop["deadman_after_s"] >= 0.2
    assert loop["held"]


def test_disconnect_hands_back_to_teleop(rig: RigRun, loop: dict) -> None:
    assert loop  # the script ran and disconnected
    assert wait_for(lambda: rig.observer.status is not None and rig.observer.status.pairs[0].source == "teleop", 30), (
        rig.observer.status
    )
    assert wait_for(lambda: not rig.observer.status.pairs[0].gated_off, 30), rig.observer.status  # type: ignore[union-attr]
