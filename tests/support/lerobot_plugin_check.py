"""Runs in .venv-lerobot: LeRobot 0.4.4 finds the igbt plugin and reads a running rig through it.

tests/test_lerobot_plugin.py starts the rig (real processes, emulated buses) and runs this script;
it prints one JSON line of what LeRobot saw. Steps: register_third_party_plugins() (LeRobot's own
discovery), make_robot_from_config / make_teleoperator_from_config from the registered config
classes, connect, 20 observations and actions, then the emulated operator's hand grips the leader
at a new pose and the script waits (bounded) until get_action and the follower's observation show it.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from lerobot.robots import RobotConfig, make_robot_from_config
from lerobot.teleoperators import TeleoperatorConfig, make_teleoperator_from_config
from lerobot.utils.import_utils import register_third_party_plugins


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--endpoint", required=True)
    ap.add_argument("--rig-config", required=True)
    ap.add_argument("--calibration-dir", required=True)
    ap.add_argument("--push-rad", type=float, default=0.4)
    args = ap.parse_args()

    register_third_party_plugins()
    out: dict = {
        "robot_types": sorted(RobotConfig.get_known_choices()),
        "teleop_types": sorted(TeleoperatorConfig.get_known_choices()),
    }
    robot_cfg = RobotConfig.get_choice_class("igbt_follower")(
        rig_config=args.rig_config,
        endpoint=args.endpoint,
        calibration_dir=Path(args.calibration_dir),
        connect_timeout_s=60.0,
    )
    teleop_cfg = TeleoperatorConfig.get_choice_class("igbt_leader")(
        rig_config=args.rig_config,
        endpoint=args.endpoint,
        calibration_dir=Path(args.calibration_dir),
        connect_timeout_s=60.0,
    )
    robot = make_robot_from_config(robot_cfg)
    teleop = make_teleoperator_from_config(teleop_cfg)
    out["robot_class"] = type(robot).__module__ + "." + type(robot).__name__
    out["teleop_class"] = type(teleop).__module__ + "." + type(teleop).__name__
    out["observation_features"] = {k: getattr(v, "__name__", str(v)) for k, v in robot.observation_features.items()}
    out["action_features"] = {k: v.__name__ for k, v in robot.action_features.items()}
    out["teleop_action_features"] = {k: v.__name__ for k, v in teleop.action_features.items()}
    out["connected_before"] = [robot.is_connected, teleop.is_connected]
    try:
        check_connected(robot, teleop, args, out)
    finally:
        # Zenoh's callback threads keep the interpreter alive while a session is open.
        for dev in (robot, teleop):
            if dev.is_connected:
                dev.disconnect()
    out["connected_after"] = [robot.is_connected, teleop.is_connected]
    print(json.dumps(out))


def check_connected(robot, teleop, args, out: dict) -> None:
    teleop.connect()
    robot.connect()
    out["connected"] = [robot.is_connected, teleop.is_connected]
    out["calibrated"] = [robot.is_calibrated, teleop.is_calibrated]
    observations, actions, sent = [], [], []
    for _ in range(20):
        observations.append(robot.get_observation())
        action = teleop.get_action()
        actions.append(action)
        sent.append(robot.send_action(action))
        teleop.send_feedback({})
        time.sleep(1 / 30)
    out["observations"], out["actions"], out["sent"] = observations, actions, sent

    # The emulated operator grips the leader at a new pose (SimOperatorInput, docs/protocol.md).
    import zenoh

    from agents.messages import SimOperatorInput, encode, key

    leader = teleop.arm_names[0]
    joint = teleop.joints[0].feature
    start = actions[-1][f"{joint}.pos"]
    target = start + args.push_rad
    n = len(teleop.joints)
    session = teleop.client._session
    assert isinstance(session, zenoh.Session)
    session.put(
        key(teleop.rig.name, leader, "sim", "operator"),
        encode(
            SimOperatorInput(
                seq=1,
                stamp_ns=time.time_ns(),
                arm=leader,
                torque_n_m=[0.0] * n,
                hold_q_rad=[target, *list(actions[-1].values())[1:]],
                stiffness_n_m_per_rad=[6.0] * n,
                damping_n_m_s_per_rad=[0.6] * n,
                max_torque_n_m=[0.4] * n,
            )
        ),
    )
    deadline = time.monotonic() + 30.0
    pushed_action = pushed_obs = None
    while time.monotonic() < deadline:
        action = teleop.get_action()
        obs = robot.get_observation()
        if abs(action[f"{joint}.pos"] - target) < 0.05 and abs(obs[f"{joint}.pos"] - target) < 0.1:
            pushed_action, pushed_obs = action, obs
            break
        time.sleep(1 / 30)
    out["push"] = {
        "joint": joint,
        "start": start,
        "target": target,
        "action": pushed_action or teleop.get_action(),
        "observation": pushed_obs or robot.get_observation(),
        "reached": pushed_action is not None,
        "why": _why_not_following(robot),
    }
    out["finite"] = all(math.isfinite(v) for o in observations for v in o.values())
    out["stopped_connect"] = _connect_while_stopped(robot, session, args)


def _connect_while_stopped(robot, session, args) -> dict:
    """Stop the rig (as its UI's Stop does), connect a second igbt_follower: its connect() must
    refuse with the hold's reason. Release the stop; a third connects once the rig follows again."""
    from lerobot.robots import RobotConfig, make_robot_from_config

    from agents.messages import ControlRequest, encode, key

    def put(seq: int, stop: bool) -> None:
        session.put(key(robot.rig.name, "control"), encode(ControlRequest(seq=seq, stamp_ns=time.time_ns(), stop=stop)))

    def follower(timeout_s: float):
        cfg = RobotConfig.get_choice_class("igbt_follower")(
            rig_config=args.rig_config,
            endpoint=args.endpoint,
            calibration_dir=Path(args.calibration_dir),
            connect_timeout_s=timeout_s,
        )
        return make_robot_from_config(cfg)

    out: dict = {}
    put(time.time_ns() // 1000, True)
    held = follower(3.0)
    try:
        held.connect()
        out["refused"] = ""
        held.disconnect()
    except Exception as exc:  # noqa: BLE001 - the test reads the type and the message
        out["refused"] = f"{type(exc).__name__}: {exc}"
    out["connected_after_refusal"] = held.is_connected
    put(time.time_ns() // 1000, False)
    again = follower(60.0)
    again.connect()
    out["following_again"] = robot.client.not_following(robot.pairs) == ""
    again.disconnect()
    return out


def _why_not_following(robot) -> dict:
    """What the follower's agent and the coordinator said at the end of the push (for a failure)."""
    out: dict = {}
    for arm in robot.arm_names:
        st = robot.client.state(arm, 60.0)
        out[arm] = {"holding": st.holding, "hold_reason": st.hold_reason, "fault": st.fault, "torque_on": st.torque_on}
    status = robot.client.status(60.0)
    out["pairs"] = {p.name: {"gated_off": p.gated_off, "reason": p.reason} for p in status.pairs}
    return out


if __name__ == "__main__":
    main()
