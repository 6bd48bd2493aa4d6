"""Drives emulated buses with LeRobot's own Dynamixel driver; run by .venv-lerobot's python.

    .venv-lerobot/bin/python tests/support/lerobot_driver_check.py --koch PTY --xm430 PTY --calibration-dir DIR

``--koch`` is an `igbt emulate --config configs/koch.toml --arm follower` pty, driven by
LeRobot's ``KochFollower`` (its real class and config; calibration comes from a file in DIR,
written the way LeRobot writes it, after LeRobot's ``DynamixelMotorsBus`` wrote the same values
to the servos). ``--xm430`` is an `igbt emulate --config configs/xm430_pair.toml --arm follower`
pty (one XM430-W350 at 4 Mbps), driven by ``DynamixelMotorsBus`` directly.

Nothing is asserted here: every step records what LeRobot saw, or the exception it raised,
and the last stdout line is one JSON object ``{"koch": {step: ...}, "xm430": {step: ...}}``
that tests/test_lerobot_driver.py checks. A step after a failed one is recorded as skipped.

The one thing not LeRobot's: dynamixel-sdk's PortHandler waits longer for each answer
(tests/support/emulated_bus.py, PatientPort), so a busy 2-core machine does not drop answers; packets,
parsing and every call path stay the SDK's and LeRobot's.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import dynamixel_sdk
from emulated_bus import PatientPort
from lerobot.motors import Motor, MotorCalibration, MotorNormMode
from lerobot.motors.dynamixel import DynamixelMotorsBus, OperatingMode
from lerobot.robots.koch_follower import KochFollower, KochFollowerConfig

# Before LeRobot builds its buses: it looks the class up at init (dynamixel_sdk.PortHandler(port)),
# not at import, so patching after the imports is enough.
dynamixel_sdk.PortHandler = PatientPort

ROBOT_ID = "emulated"
#: Half-width in ticks of the calibrated range of the Koch joints that do not turn a full circle,
#: around the half-turn homing (2047): 1000 ticks is 1.53 rad, inside their +-1.74 rad.
KOCH_SPAN = 1000
#: Koch gripper range in ticks: its jaw turns from 0 (closed, where the emulated arm starts and
#: the half-turn homing puts tick 2047) to -2.45 rad (1597 ticks lower).
KOCH_GRIPPER_RANGE = (2047 - 1500, 2047 + 20)
#: Moves sent with send_action, in LeRobot's normalized units (RANGE_M100_100, gripper RANGE_0_100).
KOCH_MOVES = {"shoulder_pan": 12.0, "shoulder_lift": -8.0, "elbow_flex": 8.0, "wrist_flex": -8.0, "wrist_roll": -15.0}
KOCH_GRIPPER_UPRIGHT = 80.0
KOCH_GRIPPER_TARGET = 55.0
RAD_PER_TICK = 2 * math.pi / 4096
XM430_BAUD = 4_000_000  # configs/xm430_pair.toml
XM430_MOVES_DEG = (-25.0, 20.0)

HOLD_S = 0.6  # how long the positions are watched after torque-on
TRACK_S = 10.0  # how long send_action may take to get there (the check is on position, not time)
KOCH_STOP_UNITS = 1.0  # a goal counts as reached when every joint is this close (the test allows more)
XM430_STOP_DEG = 0.5


class Steps:
    """Runs named steps in order; records each result or its exception; skips after a failure."""

    def __init__(self) -> None:
        self.out: dict[str, dict] = {}
        self.failed: str | None = None

    def run(self, name: str, fn: Callable[[], dict]) -> dict | None:
        if self.failed:
            self.out[name] = {"skipped": f"step {self.failed!r} failed"}
            return None
        t0 = time.monotonic()
        try:
            res = fn()
        except BaseException as e:  # noqa: BLE001 - recorded for the test to show
            self.failed = name
            self.out[name] = {"error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()[-3000:]}
            return None
        res["elapsed_s"] = round(time.monotonic() - t0, 3)  # for the reader; nothing checks it
        self.out[name] = res
        return res


def calib_json(cal: dict[str, MotorCalibration]) -> dict[str, dict]:
    return {m: vars(c).copy() for m, c in cal.items()}


def settle(bus: DynamixelMotorsBus, timeout_s: float = 5.0) -> dict[str, int]:
    """Raw positions once two reads 0.2 s apart agree within 2 ticks (torque off: the arm at rest)."""
    prev = bus.sync_read("Present_Position", normalize=False)
    deadline = time.monotonic() + timeout_s
    while True:
        time.sleep(0.2)
        now = bus.sync_read("Present_Position", normalize=False)
        if all(abs(now[m] - prev[m]) <= 2 for m in now) or time.monotonic() > deadline:
            return now
        prev = now


def watch(bus: DynamixelMotorsBus, ref: dict[str, int]) -> dict:
    """Raw positions for HOLD_S after torque-on: the largest departure from ``ref`` per motor."""
    samples = []
    end = time.monotonic() + HOLD_S
    while time.monotonic() < end:
        samples.append(bus.sync_read("Present_Position", normalize=False))
        time.sleep(0.05)
    return {
        "reference": ref,
        "first": samples[0],
        "last": samples[-1],
        "samples": len(samples),
        "max_departure": {m: max(abs(s[m] - ref[m]) for s in samples) for m in ref},
    }


def wrong_model_check(port: str, motor_id: int, wrong_model: str) -> dict:
    bus = DynamixelMotorsBus(port, {"m": Motor(motor_id, wrong_model, MotorNormMode.RANGE_M100_100)})
    try:
        bus.connect()
    except RuntimeError as e:
        return {"raised": True, "message": str(e)}
    finally:
        if bus.is_connected:
            bus.disconnect(disable_torque=False)
    return {"raised": False}


# ---------------------------------------------------------------- Koch follower (KochFollower)


def koch_motors() -> dict[str, Motor]:
    body = MotorNormMode.RANGE_M100_100
    return {
        "shoulder_pan": Motor(1, "xl430-w250", body),
        "shoulder_lift": Motor(2, "xl430-w250", body),
        "elbow_flex": Motor(3, "xl330-m288", body),
        "wrist_flex": Motor(4, "xl330-m288", body),
        "wrist_roll": Motor(5, "xl330-m288", body),
        "gripper": Motor(6, "xl330-m288", MotorNormMode.RANGE_0_100),
    }


def to_normalized(cal: MotorCalibration, mode: MotorNormMode, ticks: float) -> float:
    """LeRobot's normalized value of a position in ticks (RANGE_M100_100 or RANGE_0_100)."""
    frac = (ticks - cal.range_min) / (cal.range_max - cal.range_min)
    return frac * 100 if mode is MotorNormMode.RANGE_0_100 else frac * 200 - 100


def koch(port: str, calibration_dir: Path, q0: list[float]) -> dict:
    steps = Steps()
    st: dict = {}

    def connect() -> dict:
        bus = DynamixelMotorsBus(port, koch_motors())
        bus.connect()  # handshake: pings every ID and compares the model numbers
        st["bus"] = bus
        return {
            "connected": bus.is_connected,
            "baudrate": bus.get_baudrate(),
            "models": {m: bus.read("Model_Number", m, normalize=False) for m in bus.motors},
            "expected_models": {m: bus.model_number_table[mo.model] for m, mo in bus.motors.items()},
            "wrong_model": wrong_model_check(port, 1, "xl330-m288"),
        }

    def calibrate() -> dict:
        bus: DynamixelMotorsBus = st["bus"]
        factory = bus.read_calibration()
        bus.disable_torque()
        at_rest = settle(bus)
        homings = bus.set_half_turn_homings()  # LeRobot's calibration step: Homing_Offset = 2047 - position
        after_homing = bus.sync_read("Present_Position", normalize=False)
        cal = {}
        for m, mo in bus.motors.items():
            if m in ("shoulder_pan", "wrist_roll"):
                lo, hi = 0, 4095  # full-turn joints, as KochFollower.calibrate() sets them
            elif m == "gripper":
                lo, hi = KOCH_GRIPPER_RANGE
            else:
                lo, hi = 2047 - KOCH_SPAN, 2047 + KOCH_SPAN
            cal[m] = MotorCalibration(id=mo.id, drive_mode=0, homing_offset=homings[m], range_min=lo, range_max=hi)
        bus.write_calibration(cal)
        read_back = bus.read_calibration()
        st["calibration"] = cal
        # The file KochFollower loads (<calibration_dir>/<id>.json), in LeRobot's own format.
        calibration_dir.mkdir(parents=True, exist_ok=True)
        (calibration_dir / f"{ROBOT_ID}.json").write_text(json.dumps(calib_json(cal), indent=4))
        st["before_torque_on"] = settle(bus)
        bus.disconnect(disable_torque=True)
        return {
            "factory": calib_json(factory),
            "at_rest": at_rest,
            "homings": homings,
            "after_homing": after_homing,
            "written": calib_json(cal),
            "read_back": calib_json(read_back),
        }

    def robot_connect() -> dict:
        robot = KochFollower(KochFollowerConfig(port=port, id=ROBOT_ID, calibration_dir=calibration_dir))
        loaded = calib_json(robot.calibration)
        robot.connect()  # model check, is_calibrated (else it would ask on stdin), configure, torque on
        st["robot"] = robot
        bus = robot.bus
        reg = {
            r: bus.sync_read(r, normalize=False)
            for r in (
                "Torque_Enable",
                "Operating_Mode",
                "Return_Delay_Time",
                "Position_P_Gain",
                "Position_I_Gain",
                "Position_D_Gain",
                "Goal_Current",
                "Current_Limit",
                "Goal_Position",
            )
        }
        return {
            "loaded_calibration": loaded,
            "is_calibrated": robot.is_calibrated,
            "is_connected": robot.is_connected,
            "registers": reg,
        }

    def hold() -> dict:
        return watch(st["robot"].bus, st["before_torque_on"])

    def observe() -> dict:
        robot: KochFollower = st["robot"]
        raw_before = robot.bus.sync_read("Present_Position", normalize=False)
        obs = robot.get_observation()
        raw_after = robot.bus.sync_read("Present_Position", normalize=False)
        st["obs"] = obs
        return {
            "observation": obs,
            "raw_before": raw_before,
            "raw_after": raw_after,
            "features": sorted(robot.observation_features),
        }

    def track() -> dict:
        robot: KochFollower = st["robot"]
        # Two goals, held the way a teleop loop holds them (the same action every 20 ms): first the
        # rig's start pose (configs/koch.toml q0_rad: forearm up, where gravity is about zero; the
        # torque-off arm sagged away from it), then a move of every joint around it.
        upright = {
            f"{m}.pos": to_normalized(
                st["calibration"][m],
                robot.bus.motors[m].norm_mode,
                2048 + q / RAD_PER_TICK + st["calibration"][m].homing_offset,
            )
            for m, q in zip(robot.bus.motors, q0, strict=True)
        }
        upright["gripper.pos"] = KOCH_GRIPPER_UPRIGHT
        moved = {k: v + KOCH_MOVES.get(k.removesuffix(".pos"), 0.0) for k, v in upright.items()}
        moved["gripper.pos"] = KOCH_GRIPPER_TARGET
        phases = []
        for action in (upright, moved):
            sent, obs, n, near = {}, {}, 0, 0
            end = time.monotonic() + TRACK_S
            while time.monotonic() < end and near < 3:  # 3 observations in a row near the goal
                sent = robot.send_action(action)
                n += 1
                time.sleep(0.02)
                obs = robot.get_observation()
                near = near + 1 if all(abs(obs[k] - v) < KOCH_STOP_UNITS for k, v in action.items()) else 0
            reg = {
                r: robot.bus.sync_read(r, normalize=False)
                for r in ("Goal_Position", "Present_Position", "Goal_Current", "Present_Current")
            }
            phases.append(
                {
                    "action": action,
                    "sent": sent,
                    "final": obs,
                    "actions_sent": n,
                    "error": {k: obs[k] - v for k, v in action.items()},
                    "registers": reg,
                }
            )
        return {"start": st["obs"], "phases": phases}

    def disconnect() -> dict:
        robot: KochFollower = st["robot"]
        robot.disconnect()  # disable_torque_on_disconnect defaults to True
        check = DynamixelMotorsBus(port, koch_motors())
        check.connect()
        torque = check.sync_read("Torque_Enable", normalize=False)
        check.disconnect(disable_torque=False)
        return {"robot_is_connected": robot.is_connected, "torque_after": torque}

    for name, fn in (
        ("connect", connect),
        ("calibration", calibrate),
        ("robot_connect", robot_connect),
        ("torque_on_hold", hold),
        ("observation", observe),
        ("send_action", track),
        ("disconnect", disconnect),
    ):
        steps.run(name, fn)
    for key in ("robot", "bus"):
        obj = st.get(key)
        if obj is not None and obj.is_connected:
            try:
                obj.disconnect() if key == "robot" else obj.disconnect(disable_torque=False)
            except Exception:  # noqa: BLE001 - best effort after a failed step
                pass
    return steps.out


# ------------------------------------------------------------ XM430-W350 (DynamixelMotorsBus)


def xm430(port: str) -> dict:
    steps = Steps()
    st: dict = {}
    motors = {"joint1": Motor(1, "xm430-w350", MotorNormMode.DEGREES)}

    def connect() -> dict:
        bus = DynamixelMotorsBus(port, motors)
        # LeRobot's buses start at 1 Mbps; this rig runs at 4 Mbps. Open without the handshake,
        # set the rate with LeRobot's set_baudrate, reopen with the handshake (the model check).
        bus.connect(handshake=False)
        bus.set_baudrate(XM430_BAUD)
        bus.disconnect(disable_torque=False)
        bus.connect()
        st["bus"] = bus
        wrong = DynamixelMotorsBus(port, {"m": Motor(1, "xl430-w250", MotorNormMode.DEGREES)})
        wrong.connect(handshake=False)
        wrong.set_baudrate(XM430_BAUD)
        wrong.disconnect(disable_torque=False)
        wrong_model: dict[str, object]
        try:
            wrong.connect()
            wrong_model = {"raised": False}
        except RuntimeError as e:
            wrong_model = {"raised": True, "message": str(e)}
        finally:
            if wrong.is_connected:
                wrong.disconnect(disable_torque=False)
        return {
            "connected": bus.is_connected,
            "baudrate": bus.get_baudrate(),
            "model": bus.read("Model_Number", "joint1", normalize=False),
            "expected_model": bus.model_number_table["xm430-w350"],
            "wrong_model": wrong_model,
        }

    def calibrate() -> dict:
        bus: DynamixelMotorsBus = st["bus"]
        factory = bus.read_calibration()
        bus.disable_torque()
        at_rest = settle(bus)
        homings = bus.set_half_turn_homings()
        after_homing = bus.sync_read("Present_Position", normalize=False)
        cal = {
            "joint1": MotorCalibration(
                id=1, drive_mode=0, homing_offset=homings["joint1"], range_min=2047 - 1600, range_max=2047 + 1600
            )
        }
        bus.write_calibration(cal)
        read_back = bus.read_calibration()
        return {
            "factory": calib_json(factory),
            "at_rest": at_rest,
            "homings": homings,
            "after_homing": after_homing,
            "written": calib_json(cal),
            "read_back": calib_json(read_back),
            "is_calibrated": bus.is_calibrated,
        }

    def configure() -> dict:
        bus: DynamixelMotorsBus = st["bus"]
        bus.configure_motors()  # Return_Delay_Time 0
        bus.write("Operating_Mode", "joint1", OperatingMode.POSITION.value)
        bus.write("Position_P_Gain", "joint1", 800)
        bus.write("Position_D_Gain", "joint1", 100)
        st["before_torque_on"] = settle(bus)
        return {
            r: bus.read(r, "joint1", normalize=False)
            for r in (
                "Return_Delay_Time",
                "Operating_Mode",
                "Position_P_Gain",
                "Position_D_Gain",
                "Torque_Enable",
                "Goal_Position",
            )
        }

    def hold() -> dict:
        bus: DynamixelMotorsBus = st["bus"]
        bus.enable_torque()
        res = watch(bus, st["before_torque_on"])
        res["torque"] = bus.read("Torque_Enable", "joint1", normalize=False)
        return res

    def observe() -> dict:
        bus: DynamixelMotorsBus = st["bus"]
        raw_before = bus.sync_read("Present_Position", normalize=False)
        deg = bus.sync_read("Present_Position")
        raw_after = bus.sync_read("Present_Position", normalize=False)
        st["deg"] = deg["joint1"]
        return {"degrees": deg, "raw_before": raw_before, "raw_after": raw_after}

    def track() -> dict:
        bus: DynamixelMotorsBus = st["bus"]
        out = []
        target = st["deg"]
        for move in XM430_MOVES_DEG:
            target += move
            deg, near = None, 0
            end = time.monotonic() + TRACK_S
            while time.monotonic() < end and near < 3:
                bus.sync_write("Goal_Position", {"joint1": target})
                time.sleep(0.02)
                deg = bus.sync_read("Present_Position")["joint1"]
                near = near + 1 if abs(deg - target) < XM430_STOP_DEG else 0
            out.append(
                {
                    "target": target,
                    "final": deg,
                    "error": deg - target,
                    "goal_raw": bus.read("Goal_Position", "joint1", normalize=False),
                }
            )
        return {"moves": out}

    def disconnect() -> dict:
        bus: DynamixelMotorsBus = st["bus"]
        bus.disconnect()  # torque off, then close
        check = DynamixelMotorsBus(port, motors)
        check.connect(handshake=False)
        check.set_baudrate(XM430_BAUD)
        torque = check.read("Torque_Enable", "joint1", normalize=False)
        check.disconnect(disable_torque=False)
        return {"is_connected": bus.is_connected, "torque_after": torque}

    for name, fn in (
        ("connect", connect),
        ("calibration", calibrate),
        ("configure", configure),
        ("torque_on_hold", hold),
        ("observation", observe),
        ("send_action", track),
        ("disconnect", disconnect),
    ):
        steps.run(name, fn)
    bus = st.get("bus")
    if bus is not None and bus.is_connected:
        try:
            bus.disconnect()
        except Exception:  # noqa: BLE001 - best effort after a failed step
            pass
    return steps.out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--koch", required=True)
    ap.add_argument("--xm430", required=True)
    ap.add_argument("--calibration-dir", required=True, type=Path)
    ap.add_argument("--koch-q0", required=True, type=json.loads, help="the rig's start pose, JSON list in rad")
    args = ap.parse_args()
    print(
        json.dumps({"koch": koch(args.koch, args.calibration_dir, args.koch_q0), "xm430": xm430(args.xm430)}),
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
