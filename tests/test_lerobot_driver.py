"""LeRobot 0.4.4's own Dynamixel code drives the emulated Koch follower and XM430 buses.

An outside client, not our driver: LeRobot's ``KochFollower`` (its real class, with a
``KochFollowerConfig``) on the bus of `igbt emulate --config configs/koch.toml --arm follower`,
and its ``DynamixelMotorsBus`` directly on `igbt emulate --config configs/xm430_pair.toml --arm
follower`. Our driver writes Goal = Present before every torque-on and sets every register it
relies on; LeRobot does not, so these tests see what real servos would do for it: connect with
the model check, calibration written and read back, configure, torque on without a goal (the arm
must stay where it is), observations, send_action reaching its goals on every joint (the Koch
gripper in Current-based Position mode included), disconnect with torque off.

LeRobot lives in .venv-lerobot (`make test` builds it with scripts/install_lerobot_venv.sh);
tests/support/lerobot_driver_check.py runs there, both emulators being real `igbt emulate` processes,
and prints what LeRobot saw as one JSON line, which the tests below check step by step.
"""

from __future__ import annotations

import json
import os
import subprocess

import pytest
from emulated_bus import KOCH, ROOT, XM430, emulated_bus, rig_config

LEROBOT_PY = ROOT / ".venv-lerobot" / "bin" / "python"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        not LEROBOT_PY.exists(),
        reason=f"{LEROBOT_PY} is missing: `make test` builds .venv-lerobot (or `make lerobot-venv`, about 2 minutes)",
    ),
]

KOCH_MOTORS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
#: LeRobot's model numbers (lerobot.motors.dynamixel.tables), which the emulator must answer.
KOCH_MODELS = {
    "shoulder_pan": 1060,
    "shoulder_lift": 1060,
    "elbow_flex": 1200,
    "wrist_flex": 1200,
    "wrist_roll": 1200,
    "gripper": 1200,
}
#: "No movement" after torque-on without a goal: a few ticks (1 tick = 0.088 deg).
HOLD_TICKS = 5
#: send_action: how close each joint must get, in LeRobot's normalized units. Body joints are
#: RANGE_M100_100 over the calibrated range (2000 ticks: 1 unit = 10 ticks; the full-turn
#: shoulder_pan and wrist_roll 4095 ticks: 1 unit = 20 ticks), the gripper RANGE_0_100 over
#: 1520 ticks (1 unit = 15 ticks).
KOCH_TRACK_UNITS = {"gripper": 2.0, **dict.fromkeys(KOCH_MOTORS[:-1], 1.5)}
XM430_TRACK_DEG = 1.0


@pytest.fixture(scope="module")
def lerobot(tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("lerobot-driver")
    q0 = rig_config(KOCH)["arms"]["follower"]["sim"]["urdf_arm"]["q0_rad"]
    with emulated_bus(KOCH, "follower", tmp / "koch") as koch, emulated_bus(XM430, "follower", tmp / "xm430") as xm430:
        env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf-home")}
        proc = subprocess.run(
            [
                str(LEROBOT_PY),
                str(ROOT / "tests" / "support" / "lerobot_driver_check.py"),
                "--koch",
                koch,
                "--xm430",
                xm430,
                "--calibration-dir",
                str(tmp / "calibration"),
                "--koch-q0",
                json.dumps(q0),
            ],
            capture_output=True,
            text=True,
            env=env,
            timeout=240,
            cwd=ROOT,
            check=False,
        )
    if proc.returncode != 0 or not proc.stdout.strip():
        hint = (
            "\n.venv-lerobot lacks LeRobot's motor packages: rebuild it (`make lerobot-venv`)"
            if "ModuleNotFoundError" in proc.stderr
            else ""
        )
        pytest.fail(f"tests/support/lerobot_driver_check.py exited {proc.returncode}{hint}:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def step(out: dict, rig: str, name: str) -> dict:
    res = out[rig][name]
    if "error" in res:
        pytest.fail(f"LeRobot raised in {rig} {name}: {res['error']}\n{res['traceback']}")
    if "skipped" in res:
        pytest.fail(f"{rig} {name} did not run: {res['skipped']}")
    return res


def departures_ok(res: dict) -> None:
    moved = {m: d for m, d in res["max_departure"].items() if d > HOLD_TICKS}
    assert not moved, (
        f"torque-on without a goal moved the servos (max ticks from the pre-torque position "
        f"{moved}); a real servo holds where it is. Before {res['reference']}, "
        f"first read after {res['first']}, last {res['last']}"
    )


# ------------------------------------------------------------------------------ Koch follower


def test_koch_connect_checks_the_models(lerobot: dict) -> None:
    res = step(lerobot, "koch", "connect")
    assert res["connected"] and res["baudrate"] == 1_000_000
    assert res["models"] == res["expected_models"] == KOCH_MODELS
    wrong = res["wrong_model"]
    assert wrong["raised"], "LeRobot's model check passed an XL430-W250 declared as an XL330-M288"
    assert "expected 1200, found 1060" in wrong["message"]


def test_koch_calibration_written_read_back_and_loaded(lerobot: dict) -> None:
    res = step(lerobot, "koch", "calibration")
    assert all(
        c == {"id": c["id"], "drive_mode": 0, "homing_offset": 0, "range_min": 0, "range_max": 4095}
        for c in res["factory"].values()
    ), res["factory"]
    # Present Position = actual position + Homing Offset: LeRobot's half-turn homing puts each at 2047.
    assert all(abs(p - 2047) <= 2 for p in res["after_homing"].values()), res["after_homing"]
    assert res["read_back"] == res["written"]
    con = step(lerobot, "koch", "robot_connect")
    assert con["loaded_calibration"] == res["written"]
    # The servos hold what the file says, so KochFollower.connect() did not ask on stdin.
    assert con["is_calibrated"] and con["is_connected"]


def test_koch_configure(lerobot: dict) -> None:
    reg = step(lerobot, "koch", "robot_connect")["registers"]
    assert reg["Operating_Mode"] == {**dict.fromkeys(KOCH_MOTORS[:-1], 4), "gripper": 5}
    assert set(reg["Return_Delay_Time"].values()) == {0}
    assert (
        reg["Position_P_Gain"]["elbow_flex"],
        reg["Position_I_Gain"]["elbow_flex"],
        reg["Position_D_Gain"]["elbow_flex"],
    ) == (1500, 0, 600)
    assert set(reg["Torque_Enable"].values()) == {1}


def test_koch_torque_on_holds_position(lerobot: dict) -> None:
    departures_ok(step(lerobot, "koch", "torque_on_hold"))


def test_koch_get_observation(lerobot: dict) -> None:
    res = step(lerobot, "koch", "observation")
    cal = step(lerobot, "koch", "calibration")["written"]
    obs = res["observation"]
    assert res["features"] == sorted(f"{m}.pos" for m in KOCH_MOTORS)
    assert set(obs) == {f"{m}.pos" for m in KOCH_MOTORS}
    for m in KOCH_MOTORS:
        lo, hi = cal[m]["range_min"], cal[m]["range_max"]

        def norm(ticks: int, m: str = m, lo: int = lo, hi: int = hi) -> float:
            frac = (min(hi, max(lo, ticks)) - lo) / (hi - lo)  # LeRobot clamps to the calibrated range
            return frac * 100 if m == "gripper" else frac * 200 - 100

        # the raw reads just before and after the observation bracket it
        a, b = sorted((norm(res["raw_before"][m]), norm(res["raw_after"][m])))
        assert a - 0.3 <= obs[f"{m}.pos"] <= b + 0.3, (m, obs[f"{m}.pos"], res["raw_before"][m], res["raw_after"][m])


def test_koch_send_action_tracks_every_joint(lerobot: dict) -> None:
    res = step(lerobot, "koch", "send_action")
    for i, phase in enumerate(res["phases"]):
        assert phase["sent"] == phase["action"]  # no max_relative_target: sent as asked
        off = {k: round(e, 2) for k, e in phase["error"].items() if abs(e) > KOCH_TRACK_UNITS[k.removesuffix(".pos")]}
        assert not off, (
            f"goal {i + 1} ({'start pose' if i == 0 else 'every joint moved'}): joints off their "
            f"targets after {phase['actions_sent']} actions, in LeRobot units: {off}; "
            f"registers (raw) {phase['registers']}"
        )


def test_koch_disconnect_turns_torque_off(lerobot: dict) -> None:
    res = step(lerobot, "koch", "disconnect")
    assert not res["robot_is_connected"]
    assert set(res["torque_after"].values()) == {0}


# ------------------------------------------------------------------- XM430-W350, bus directly


def test_xm430_connect_checks_the_model(lerobot: dict) -> None:
    res = step(lerobot, "xm430", "connect")
    assert res["connected"] and res["baudrate"] == 4_000_000
    assert res["model"] == res["expected_model"] == 1020
    assert res["wrong_model"]["raised"] and "expected 1060, found 1020" in res["wrong_model"]["message"]


def test_xm430_calibration_written_and_read_back(lerobot: dict) -> None:
    res = step(lerobot, "xm430", "calibration")
    assert res["factory"]["joint1"] == {"id": 1, "drive_mode": 0, "homing_offset": 0, "range_min": 0, "range_max": 4095}
    assert abs(res["after_homing"]["joint1"] - 2047) <= 2
    assert res["read_back"] == res["written"] and res["is_calibrated"]


def test_xm430_configure(lerobot: dict) -> None:
    reg = step(lerobot, "xm430", "configure")
    assert (
        reg["Return_Delay_Time"],
        reg["Operating_Mode"],
        reg["Position_P_Gain"],
        reg["Position_D_Gain"],
        reg["Torque_Enable"],
    ) == (0, 3, 800, 100, 0)


def test_xm430_torque_on_holds_position(lerobot: dict) -> None:
    res = step(lerobot, "xm430", "torque_on_hold")
    assert res["torque"] == 1
    departures_ok(res)


def test_xm430_observation_in_degrees(lerobot: dict) -> None:
    res = step(lerobot, "xm430", "observation")
    cal = step(lerobot, "xm430", "calibration")["written"]["joint1"]
    mid = (cal["range_min"] + cal["range_max"]) / 2
    a, b = sorted((res[k]["joint1"] - mid) * 360 / 4095 for k in ("raw_before", "raw_after"))
    assert a - 0.1 <= res["degrees"]["joint1"] <= b + 0.1, res


def test_xm430_goal_position_tracks(lerobot: dict) -> None:
    moves = step(lerobot, "xm430", "send_action")["moves"]
    assert len(moves) == 2
    for mv in moves:
        assert abs(mv["error"]) <= XM430_TRACK_DEG, mv


def test_xm430_disconnect_turns_torque_off(lerobot: dict) -> None:
    res = step(lerobot, "xm430", "disconnect")
    assert not res["is_connected"] and res["torque_after"] == 0
