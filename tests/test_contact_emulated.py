"""The contact estimate against the emulator's ground truth, end to end (issue 18 part 4).

The OpenMANIPULATOR-X rig on emulated buses: real agents, coordinator and router processes,
real Zenoh, the real dynamixel-sdk against `igbt emulate` processes. A virtual operator's hand
(agents/sim/hand.py, through the emulator's side channel) pushes the leader's shoulder forward,
so that the follower's gripper tip comes down on the block beside it. While it presses, the test
takes what the UI takes: the follower's ``ArmState`` (joints, Present Current) and the
coordinator's ``PairStatus.feedforward_a``, and estimates the end-effector force with
server/contact.py. The emulator publishes the true force of the block on the arm
(``SimWorldState.contact_force_n``). Compared over the pressing samples:

- the true force is a real contact on the gripper tip (``ee_link``), over 0.5 N;
- the estimate points the same way (the angle between them below ``ANGLE_TOL_DEG``);
- its magnitude is within ``MAG_TOL`` of the truth, median over the samples.

docs/contact.md states the figures this test prints. The error comes from the follower's joint
friction (Coulomb 0.1 N*m per joint in the shipped config, which a static contact can hold in
either direction) and from the time between the state and the world sample (both about 50 Hz).
"""

from __future__ import annotations

import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
from rig_runner import RigRun, free_tcp_port

from server.contact import ContactEstimator, force_from_torque
from server.launcher import wait_for

CONFIGS = Path(__file__).resolve().parent.parent / "configs"

pytestmark = [pytest.mark.slow, pytest.mark.system]

ANGLE_TOL_DEG = 15.0
MAG_TOL = 0.20
"""With low friction: the angle and the relative error of the magnitude (medians); docs/contact.md
has the measured figures."""
SLACK_MS = 300.0
"""Staleness and deadman limits, as in tests/test_rigs_end_to_end.py (a busy two-core machine)."""

START = (0.0, -0.05, -1.40, 0.8, 0.0)
"""The wrist pitched down: leaning forward, the gripper tip (ee_link) lands on the block's top."""
PUSH_JOINT = 1
PUSH_N_M = 0.3
GRIP_N_M_PER_RAD = 6.0
GRIP_N_M_S_PER_RAD = 0.6
HAND_MAX_N_M = 0.4


def config_for(tmp: Path, coulomb_n_m: float | None = None) -> Path:
    """The shipped config with test slack (and the follower's Coulomb friction, if given) in ``tmp``."""
    raw = msgspec.toml.decode((CONFIGS / "openmanipulator_x.toml").read_bytes())
    if coulomb_n_m is not None:
        raw["arms"]["follower"]["sim"]["urdf_arm"]["friction"]["coulomb_n_m"] = coulomb_n_m
    raw.setdefault("coordinator", {})["stale_ms"] = SLACK_MS
    for arm in raw["arms"].values():
        arm["deadman_ms"] = SLACK_MS
        arm["bus"]["error_budget"] = {"retries_per_tick": 10, "max_errors_in_window": 500, "window_s": 1.0}
    path = tmp / "openmanipulator_x.toml"
    path.write_bytes(msgspec.toml.encode(raw))
    (tmp / "urdf").symlink_to(CONFIGS / "urdf")
    return path


FRICTION = {"shipped": None, "low_friction": 0.02}
"""The follower's Coulomb friction: the shipped config's (0.1 N*m per joint), or a fifth of it. (With
none at all the follower sags before its torque comes on; 0.02 N*m still holds it, creeping at
about 5 mrad/s, agents/sim/world.py.)"""


@pytest.fixture(scope="module", params=list(FRICTION))
def rig(request, tmp_path_factory):
    config = config_for(tmp_path_factory.mktemp(f"contact-{request.param}"), FRICTION[request.param])
    run = start_rig(config)
    coulomb = run.rig.arm("follower").sim.urdf_arm
    assert coulomb is not None
    yield run, float(np.max(coulomb.friction.coulomb(5)))
    run.__exit__()


def friction_bound_n(est: ContactEstimator, q_rad, coulomb_n_m: float) -> float:
    """The largest error static friction can cause: every joint holding ``coulomb_n_m`` the worst
    way, through the estimator (the sum over joints of each one's worst case)."""
    jac = est.jacobian(np.asarray(q_rad))
    eye = np.eye(jac.shape[1])
    return float(sum(coulomb_n_m * np.linalg.norm(force_from_torque(jac, eye[j])) for j in range(jac.shape[1])))


def _grip(run: RigRun, torque: list[float], stiffness: list[float], damping: list[float]) -> None:
    n = len(START)
    run.observer.push(
        "leader",
        torque,
        hold_q_rad=list(START),
        stiffness_n_m_per_rad=stiffness,
        damping_n_m_s_per_rad=damping,
        max_torque_n_m=[HAND_MAX_N_M] * n,
    )


def start_rig(config: Path) -> RigRun:
    run = RigRun(
        config, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True, emulator_priority=-5, engage_timeout_s=40
    )
    run.__enter__()
    return run


def settle_at_start(run: RigRun) -> None:
    """The hand takes the leader to START; returns once the pair is engaged and the follower still."""
    obs = run.observer
    n = len(START)
    _grip(run, [0.0] * n, [GRIP_N_M_PER_RAD] * n, [GRIP_N_M_S_PER_RAD] * n)
    assert wait_for(lambda: "follower" in obs.worlds and obs.status is not None, 10.0)

    def engaged() -> bool:
        fs = obs.states.get("follower")
        st = obs.status
        return fs is not None and not fs.holding and st is not None and not st.pairs[0].gated_off

    assert wait_for(engaged, 15.0), f"the pair never engaged: {obs.status}"

    def still_at_start() -> bool:
        world = obs.worlds["follower"]
        near = np.max(np.abs(np.asarray(world.q_rad) - START)) < 0.08
        return bool(near and np.max(np.abs(world.dq_rad_s)) < 0.05)

    assert wait_for(still_at_start, 15.0), f"the follower never came to rest at the start: {obs.worlds['follower']}"


def lean_onto_block(run: RigRun) -> None:
    """The hand pushes the leader's shoulder forward (the other joints held at START) until the
    follower presses on the block, then lets the contact settle."""
    obs = run.observer
    n = len(START)
    torque = [0.0] * n
    torque[PUSH_JOINT] = PUSH_N_M
    stiffness = [GRIP_N_M_PER_RAD] * n
    stiffness[PUSH_JOINT] = 0.0
    damping = [GRIP_N_M_S_PER_RAD] * n
    damping[PUSH_JOINT] = 0.5 * GRIP_N_M_S_PER_RAD
    _grip(run, torque, stiffness, damping)
    assert wait_for(lambda: bool(np.linalg.norm(obs.worlds["follower"].contact_force_n or [0.0]) > 0.5), 10.0), (
        f"the follower never pressed on the block: {obs.worlds['follower']}"
    )
    time.sleep(0.5)  # the contact settles


def let_go(run: RigRun) -> None:
    n = len(START)
    _grip(run, [0.0] * n, [GRIP_N_M_PER_RAD] * n, [GRIP_N_M_S_PER_RAD] * n)


def test_the_estimated_tip_force_matches_the_emulators_contact_force(rig):
    run, coulomb_n_m = rig
    obs = run.observer
    follower = run.rig.arm("follower")
    est = ContactEstimator(run.rig.resolve(follower.urdf), follower.joint_names, [j.model for j in follower.bus.joints])
    settle_at_start(run)
    time.sleep(1.0)
    free = []  # hands off at the start pose: no contact, the estimate should read little
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        fs, ps = obs.states["follower"], obs.status.pairs[0]
        free.append(np.linalg.norm(est.estimate_force(fs.q_rad, fs.current_a, ps.feedforward_a)))
        time.sleep(0.05)
    lean_onto_block(run)
    truth, estimate, frames, bounds = [], [], [], []
    t_end = time.monotonic() + 2.0
    while time.monotonic() < t_end:
        world, fs, ps = obs.worlds["follower"], obs.states["follower"], obs.status.pairs[0]
        if not ps.gated_off and not fs.holding and len(world.contact_force_n) == 3:
            truth.append(np.asarray(world.contact_force_n))
            estimate.append(est.estimate_force(fs.q_rad, fs.current_a, ps.feedforward_a))
            frames.append(world.contact_frame)
            bounds.append(friction_bound_n(est, fs.q_rad, coulomb_n_m))
        time.sleep(0.02)
    let_go(run)
    assert len(truth) > 20, f"only {len(truth)} samples while pressing"
    t, e = np.array(truth), np.array(estimate)
    tn, en = np.linalg.norm(t, axis=1), np.linalg.norm(e, axis=1)
    cos = np.einsum("ij,ij->i", t, e) / np.maximum(tn * en, 1e-9)
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    rel = np.abs(en - tn) / tn
    err = np.linalg.norm(e - t, axis=1)
    print(
        f"contact: {len(t)} samples; true |F| median {np.median(tn):.2f} N (range {tn.min():.2f}..{tn.max():.2f}), "
        f"estimate median {np.median(en):.2f} N; |F_est - F_true| median {np.median(err):.2f} N, p90 "
        f"{np.percentile(err, 90):.2f} N; magnitude error median {100 * np.median(rel):.0f} %, p90 "
        f"{100 * np.percentile(rel, 90):.0f} %; angle median {np.median(angle):.1f} deg, p90 "
        f"{np.percentile(angle, 90):.1f} deg; true median {np.round(np.median(t, axis=0), 2)}, estimate median "
        f"{np.round(np.median(e, axis=0), 2)}; free-motion |F_est| median {np.median(free):.2f} N"
    )
    assert frames.count("ee_link") > 0.8 * len(frames), f"the contact is not on the gripper tip: {set(frames)}"
    assert np.median(tn) > 0.5, f"a weak contact: {np.median(tn):.2f} N"
    # A joint at rest holds up to its Coulomb level either way, which no current shows: the error
    # is within what that friction can hide (the bound), plus 10 % of the force.
    bound = np.median(bounds)
    print(f"friction bound: median {bound:.2f} N")
    assert np.median(err) < bound + 0.1 * np.median(tn), f"error {np.median(err):.2f} N over the bound {bound:.2f} N"
    assert np.median(free) < bound, f"hands off, the estimate reads {np.median(free):.2f} N"
    assert np.median(e[:, 2]) > 0.3 * np.median(tn), "the estimate does not see the block push the tip up"
    if coulomb_n_m < 0.05:  # little friction: a close estimate
        assert np.median(angle) < ANGLE_TOL_DEG, f"the estimate points {np.median(angle):.0f} deg off the truth"
        assert np.median(rel) < MAG_TOL, f"the estimate's magnitude is {100 * np.median(rel):.0f} % off"
