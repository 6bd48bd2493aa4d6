"""Every shipped multi-joint rig end to end on emulated buses: real agents, coordinator and
router processes, real Zenoh, the real dynamixel-sdk against the emulators (one `igbt emulate`
process per arm). A virtual operator pushes the leader through the emulator's side channel
(igbt/<rig>/<arm>/sim/operator, torque per joint); the tests check that

- the follower follows the leader within a tolerance in free motion,
- the leader feels the contact: it stops at or near the follower's obstacle, the gate opens,
- with IGBT, gravity feedforward on and hands off, the follower holds still at several poses
  and the gate stays small (and is larger with the feedforward off).

The virtual operator's hand is an impedance evaluated in the leader emulator's physics
(agents/sim/hand.py): the test sets its grip (pose, stiffness, damping) over the side channel
and reads the ground truth; it never closes a loop over the network itself.

Joints without current sensing (ALOHA's leaders: XL430-W250 on forearm_roll, wrist_rotate
and gripper; Koch's follower: XL430-W250 on shoulder_pan and shoulder_lift) run the agent's
Goal-PWM gate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import pytest
from rig_runner import RigRun, free_tcp_port

from agents import messages as wire
from agents.dynamixel.table import get_model
from server.launcher import wait_for

CONFIGS = Path(__file__).resolve().parent.parent / "configs"

pytestmark = [pytest.mark.slow, pytest.mark.system]


@dataclass(frozen=True)
class RigCase:
    name: str
    pair: str
    leader: str
    follower: str
    push_joint: int
    """The joint the operator pushes toward the obstacle (the shoulder: the arm leans forward)."""
    push_n_m: float
    contact_rad: float
    """Where the follower's pushed joint meets the obstacle (from the emulated world), about."""
    free_tol_rad: float
    grip_n_m_per_rad: float
    """The virtual operator's hand (an impedance the emulator evaluates in its physics, see
    agents/sim/hand.py): stiffness and damping per joint, and the spring torque's limit (the
    leaders are gravity-free). While pushing, the pushed joint keeps half the damping."""
    grip_n_m_s_per_rad: float
    hand_max_n_m: float
    poses: tuple[tuple[float, ...], ...]
    """Hands-off poses, clear of the obstacle; the first is the start pose, the last a loaded one."""
    gate_small_a: float
    contact_margin_rad: float = 0.1


CASES = {
    "openmanipulator_x": RigCase(
        "openmanipulator_x",
        "pair",
        "leader",
        "follower",
        push_joint=1,
        push_n_m=0.3,
        contact_rad=0.62,
        free_tol_rad=0.08,
        grip_n_m_per_rad=6.0,
        grip_n_m_s_per_rad=0.6,
        hand_max_n_m=0.4,
        poses=((0.0, -0.05, -1.40, 0.05, 0.0), (0.6, -0.30, -0.90, 0.50, 0.0), (-0.9, 0.20, -1.20, 0.30, 0.0)),
        gate_small_a=0.15,
    ),
    "koch": RigCase(
        "koch",
        "pair",
        "leader",
        "follower",
        push_joint=1,
        push_n_m=-0.05,
        contact_rad=-0.60,
        free_tol_rad=0.10,
        grip_n_m_per_rad=0.6,
        grip_n_m_s_per_rad=0.06,
        hand_max_n_m=0.06,
        poses=(
            (0.0, 0.0, 1.57, 0.0, 0.0, 0.0),
            (-0.7, -0.30, 1.20, 0.40, 0.0, 0.0),
            (0.9, -0.30, 1.00, 0.30, 0.0, 0.0),
        ),
        gate_small_a=0.15,
    ),
    "aloha": RigCase(
        "aloha",
        "left",
        "left_leader",
        "left_follower",
        push_joint=1,
        push_n_m=0.8,
        contact_rad=0.75,
        # The emulated ViperX's doubled shoulder and elbow (servos = 2) run raised gains; the arm is
        # heavy and still sags a little when it leans out.
        free_tol_rad=0.20,
        grip_n_m_per_rad=24.0,
        grip_n_m_s_per_rad=6.0,
        hand_max_n_m=3.0,
        # Poses clear of the box (leaning forward over it, the arm would rest on it).
        poses=(
            (0.0, -0.16, -1.40, 0.0, 0.0, 0.0, 0.0),
            (-0.5, -0.50, -0.70, 0.0, 0.60, 0.0, 0.0),
            (0.5, -0.30, -1.00, 0.0, 0.50, 0.0, 0.0),
        ),
        gate_small_a=0.25,
        contact_margin_rad=0.15,
    ),
}


SLACK_MS = 300.0
"""Staleness and deadman limits of the test runs. The shipped configs use 100-150 ms, right for a
quiet host; this 2-core test machine runs other work beside the rig's eight processes, and a
state that arrives late gates the pair off by design, which would make a contact test flaky.
For the same reason the emulated buses get a larger retry budget (an emulator starved of CPU
answers late; a real bus that misses ten answers in a row is broken)."""
RETRIES_PER_TICK = 10
HOLD_DRIFT_RAD = 0.03
"""Hands off, the follower moves less than this in one second."""


def _derived_config(name: str, tmp: Path) -> Path:
    """The shipped config with SLACK_MS for staleness and deadman, written to ``tmp``."""
    raw = msgspec.toml.decode((CONFIGS / f"{name}.toml").read_bytes())
    raw.setdefault("coordinator", {})["stale_ms"] = SLACK_MS
    for arm in raw["arms"].values():
        arm["deadman_ms"] = SLACK_MS
        arm["bus"]["error_budget"] = {
            "retries_per_tick": RETRIES_PER_TICK,
            "max_errors_in_window": 500,
            "window_s": 1.0,
        }
    path = tmp / f"{name}.toml"
    path.write_bytes(msgspec.toml.encode(raw))
    (tmp / "urdf").symlink_to(CONFIGS / "urdf")
    return path


def _start(name: str, tmp: Path) -> RigRun:
    run = RigRun(
        _derived_config(name, tmp),
        f"tcp/127.0.0.1:{free_tcp_port()}",
        emulator_processes=True,
        emulator_priority=-5,
        engage_timeout_s=40,
    )
    run.__enter__()
    return run


@pytest.fixture(scope="module", params=list(CASES))
def rig(request, tmp_path_factory):
    case = CASES[request.param]
    run = _start(case.name, tmp_path_factory.mktemp(case.name))
    yield case, run
    run.__exit__()


def tails(run: RigRun) -> str:
    """The last lines of every child that exited (for assertion messages)."""
    return "\n".join(
        f"[{c.name} exited {c.proc.poll()}] " + " | ".join(c.lines[-3:])
        for _, c in run.launcher.children
        if c.proc.poll() is not None
    )


def world_q(run: RigRun, arm: str) -> np.ndarray:
    return np.asarray(run.observer.worlds[arm].q_rad)


def pair_status(run: RigRun, case: RigCase) -> wire.PairStatus:
    status = run.observer.status
    assert status is not None, "the coordinator has published no status yet"
    return next(p for p in status.pairs if p.name == case.pair)


def hand_limit(run: RigRun, case: RigCase) -> np.ndarray:
    """A hand never pushes a joint harder than half its servo's stall torque (the XL430s on
    ALOHA's leader wrist would otherwise fight it into an overload)."""
    stall = np.array([get_model(j.model).stall_torque_n_m for j in run.rig.arm(case.leader).bus.joints])
    return np.minimum(case.hand_max_n_m, 0.5 * stall)


def hand(run: RigRun, case: RigCase, target, timeout_s: float = 6.0, tol_rad: float = 0.05) -> bool:
    """The operator's hand grips the leader at ``target`` until it is there and still, then lets go."""
    obs, arm = run.observer, case.leader
    target = np.asarray(target, dtype=float)
    n = len(target)
    obs.push(
        arm,
        [0.0] * n,
        hold_q_rad=target.tolist(),
        stiffness_n_m_per_rad=[case.grip_n_m_per_rad] * n,
        damping_n_m_s_per_rad=[case.grip_n_m_s_per_rad] * n,
        max_torque_n_m=hand_limit(run, case).tolist(),
    )
    ok = wait_for(
        lambda: np.max(np.abs(target - world_q(run, arm))) < tol_rad and np.max(np.abs(obs.worlds[arm].dq_rad_s)) < 0.1,
        timeout_s,
        poll_s=0.02,
    )
    obs.push(arm, [0.0] * n)
    if not ok:
        st, fs = pair_status(run, case), obs.states.get(case.follower)
        print(
            f"hand: leader at {np.round(world_q(run, arm), 3)}, follower at "
            f"{np.round(world_q(run, case.follower), 3)}, target {target}; gate {np.round(st.gate_a, 3)} "
            f"{st.reason!r}; follower holding={fs.holding if fs else None} "
            f"{fs.hold_reason if fs else ''!r} {fs.fault if fs else ''!r} "
            f"goal {np.round(fs.goal_position_rad, 3) if fs else None}"
        )
    return ok


def _push_into_contact(run: RigRun, case: RigCase) -> tuple[list[float], float, float, float, list[str]]:
    """Push the leader's joint toward the obstacle; return the free-motion errors, the leader and
    follower angles and the gate after pushing on in contact, and any gate-off reasons seen."""
    obs = run.observer
    n = run.rig.arm(case.leader).n_joints
    j = case.push_joint
    hand(run, case, case.poses[0])

    def engaged() -> bool:
        fs = obs.states.get(case.follower)
        return fs is not None and not fs.holding and not pair_status(run, case).gated_off

    wait_for(engaged, 10.0)  # after start-up the follower ramps to the leader first
    start = world_q(run, case.follower)[j]
    torque = [0.0] * n
    torque[j] = case.push_n_m
    direction = np.sign(case.push_n_m)
    free_err, offs = [], []
    pose = np.asarray(case.poses[0], dtype=float)
    stiffness = [case.grip_n_m_per_rad] * n
    stiffness[j] = 0.0
    damping = [case.grip_n_m_s_per_rad] * n
    damping[j] = 0.5 * case.grip_n_m_s_per_rad
    # A hand that grips the other joints at the start pose and pushes joint j with push_n_m,
    # with a hand's damping on it (a human arm damps the contact it feels).
    obs.push(
        case.leader,
        torque,
        hold_q_rad=pose.tolist(),
        stiffness_n_m_per_rad=stiffness,
        damping_n_m_s_per_rad=damping,
        max_torque_n_m=hand_limit(run, case).tolist(),
    )
    t_end = time.monotonic() + 10.0
    while time.monotonic() < t_end:
        ql, qf = world_q(run, case.leader)[j], world_q(run, case.follower)[j]
        if direction * (qf - case.contact_rad) > -0.15:  # free motion ends short of the obstacle
            break
        if direction * (qf - start) > 0.05:  # moving, not yet near the obstacle
            free_err.append(abs(ql - qf))
        st, fs = pair_status(run, case), obs.states.get(case.follower)
        if st.gated_off or (fs is not None and fs.holding):
            reason = st.reason
            if not reason:
                assert fs is not None, "gated off without a reason and no follower state"
                reason = fs.hold_reason
            offs.append(reason)
        time.sleep(0.02)
    t_end = time.monotonic() + 1.5  # pushing on against the obstacle
    gates = []
    while time.monotonic() < t_end:
        st = pair_status(run, case)
        if st.gated_off:
            offs.append(st.reason)
        gates.append(st.gate_a[j])
        time.sleep(0.02)
    ql, qf = world_q(run, case.leader)[j], world_q(run, case.follower)[j]
    # The gate over the last half second of pushing (a stiff contact sampled at 100 Hz rings).
    gate = float(np.median(gates[len(gates) // 3 :]))
    print(f"push on joint {j}: gate {np.round(gates, 2).tolist()}")
    obs.push(case.leader, [0.0] * n)
    return free_err, ql, qf, gate, offs


def test_follower_follows_in_free_motion_and_the_leader_feels_the_contact(rig):
    case, run = rig
    for attempt in range(3):
        free_err, ql, qf, gate, offs = _push_into_contact(run, case)
        if not offs:
            break
        # The pair was gated off or the follower held / ramped (a state arrived late on this busy
        # machine): the leader is then free by design, so this push says nothing. Try once more.
        print(f"attempt {attempt}: gated off or holding during the push: {offs[:3]}")
    assert not offs, f"the pair was gated off or the follower held during the push: {offs[:3]}\n{tails(run)}"
    direction = np.sign(case.push_n_m)
    assert free_err, "the follower never moved in free motion"
    assert max(free_err) < case.free_tol_rad, f"free-motion tracking error up to {max(free_err):.3f} rad"
    assert direction * (qf - case.contact_rad) < case.contact_margin_rad, (
        f"the follower passed the obstacle: {qf:.3f} rad"
    )
    assert abs(ql - qf) < case.free_tol_rad + 0.04, (
        f"the leader passed through (leader {ql:.3f}, follower {qf:.3f}): no force feedback"
    )
    contact = np.abs(np.asarray(run.observer.worlds[case.follower].contact_torque_n_m)).max()
    assert contact > 0.01, "the follower is not touching the obstacle"
    assert gate > 0.1, f"the gate should be open in contact, got {gate:.3f} A (median of the last second)"
    hand(run, case, case.poses[0])


def test_hands_off_the_follower_holds_still_and_the_gate_stays_small(rig):
    case, run = rig
    obs = run.observer
    obs.control(feedforward=True)
    for pose in case.poses:
        for _ in range(2):  # near enough: the poses only need to differ; a second go if the first fell short
            if hand(run, case, pose, timeout_s=8.0, tol_rad=0.08):
                break
        time.sleep(2.0)  # hands off: let the pair settle
        q0, t_end, gates, stale = world_q(run, case.follower), time.monotonic() + 1.0, [], []
        while time.monotonic() < t_end:
            st = pair_status(run, case)
            if st.gated_off and st.reason.endswith("ms old"):
                # A state late under the suite's load (four arms' processes on two cores): the
                # coordinator's staleness cut, not what this test is about; the follower still holds.
                stale.append(st.reason)
            else:
                assert not st.gated_off, f"the pair is gated off at {pose}: {st.reason}\n{tails(run)}"
                gates.append(np.asarray(st.gate_a))
            time.sleep(0.05)
        assert len(gates) >= len(stale), f"the pair was cut for stale states most of the second: {stale}"
        moved = np.abs(world_q(run, case.follower) - q0)
        drift = moved.max()
        assert drift < HOLD_DRIFT_RAD, (
            f"the follower drifted {drift:.3f} rad in 1 s at {pose} (per joint "
            f"{np.round(moved, 3)}; follower now {np.round(world_q(run, case.follower), 3)}, "
            f"leader {np.round(world_q(run, case.leader), 3)})"
        )
        gate = np.median(np.asarray(gates), axis=0).max()
        assert gate < case.gate_small_a, (
            f"gate {gate:.3f} A (median) at {pose} with feedforward (follower at "
            f"{np.round(world_q(run, case.follower), 3)}, "
            f"contact {np.round(run.observer.worlds[case.follower].contact_torque_n_m, 2)})"
        )
    # The last (loaded) pose without feedforward: the gate is the raw holding current, which
    # opens the leader's loop toward the sagging follower; the pair sinks, or at least the gate grows.
    obs.control(feedforward=False)
    try:
        q0, t_end, gates_off = world_q(run, case.follower), time.monotonic() + 1.5, []
        while time.monotonic() < t_end:
            gates_off.append(np.asarray(pair_status(run, case).gate_a))
            time.sleep(0.05)
        sank = np.abs(world_q(run, case.follower) - q0).max()
        without = np.median(np.asarray(gates_off), axis=0).max()
        assert sank > HOLD_DRIFT_RAD or without > gate + 0.03, (
            f"without feedforward: gate {without:.3f} A (with: {gate:.3f} A), follower moved {sank:.3f} rad"
        )
    finally:
        obs.control(feedforward=True)
