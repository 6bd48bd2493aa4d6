"""server.ui.operator: the spring, the end-effector kinematics, and the drag handle on an emulated OMX pair.

The rig part runs `igbt demo --no-ui` on tests/data/omx_pair.toml (two emulated
OpenMANIPULATOR-X, urdf_arm worlds; every process its own, so the UI in this test's
process cannot starve an emulator of the GIL) and the UI in this process on a real viser server;
a drag is what the gizmo's callback does (``LeaderOperator.drag_to``), and the leader's
true motion is read from igbt/<rig>/leader/sim/world.
"""

from pathlib import Path

import numpy as np
import pytest
from rig_runner import Observer, free_tcp_port
from ui_rig import start_demo

from agents.config import load_rig
from agents.sim.urdf_arm import UrdfArmWorld
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import wait_for
from server.ui.operator import MAX_FORCE_N, SPRING_N_PER_M, EndEffector, spring_force

pytestmark = pytest.mark.system

ROOT = Path(__file__).resolve().parent.parent
OMX = ROOT / "tests" / "data" / "omx_pair.toml"
URDF = ROOT / "configs" / "urdf" / "openmanipulator_x.urdf"
JOINTS = ["joint1", "joint2", "joint3", "joint4", "gripper"]


def test_spring_force_is_linear_then_capped():
    f = spring_force(np.array([0.01, 0.0, 0.0]), np.zeros(3))
    assert np.allclose(f, [SPRING_N_PER_M * 0.01, 0.0, 0.0])
    far = spring_force(np.array([0.0, 0.0, -10.0]), np.zeros(3))
    assert np.linalg.norm(far) == pytest.approx(MAX_FORCE_N)
    assert far[2] < 0 and far[0] == 0.0


def test_end_effector_matches_the_emulators_kinematics():
    ee = EndEffector(str(URDF), JOINTS)
    world = UrdfArmWorld(str(URDF))
    assert ee.frame == "ee_link"
    q = np.array([0.4, -0.3, 0.5, 0.2, 0.1])
    assert np.allclose(ee.position(q), world.frame_position("ee_link", q))
    # Bus order differs from the URDF order: the mapping follows the names.
    swapped = EndEffector(str(URDF), ["joint2", "joint1", "joint3", "joint4", "gripper"])
    assert np.allclose(swapped.position([-0.3, 0.4, 0.5, 0.2, 0.1]), world.frame_position("ee_link", q))


def test_the_hands_damping_damps_the_drag_spring_at_each_joint():
    """D_j = 2 zeta sqrt(k |J_j|^2 M_jj), from the emulator's own kinematics and pinocchio's inertia."""
    import pinocchio as pin

    from server.ui.operator import HAND_DAMPING_RATIO

    ee = EndEffector(str(URDF), JOINTS)
    world = UrdfArmWorld(str(URDF))
    q = np.array([0.3, -0.2, -0.9, 0.4, 0.0])
    jac = world.frame_jacobian("ee_link", q)[:3]
    model = pin.buildModelFromUrdf(str(URDF))
    inertia = np.diag(pin.crba(model, model.createData(), q))
    expect = 2 * HAND_DAMPING_RATIO * np.sqrt(SPRING_N_PER_M * (jac * jac).sum(axis=0) * inertia)
    assert np.allclose(ee.hand_damping(q), expect)
    assert ee.hand_damping(q)[1] > 0.05 and ee.hand_damping(q)[4] == 0.0  # the gripper does not move ee_link


@pytest.mark.slow
def test_dragging_the_handle_moves_the_emulated_leader():
    viser = pytest.importorskip("viser")  # noqa: F841
    from server.ui.app import UiApp, UiOptions

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    rig = load_rig(OMX)
    demo = start_demo(OMX, endpoint, "--no-ui")
    session = app = obs = None
    try:
        obs = Observer(rig, endpoint)
        session = open_session(ZenohConfig(mode="client", connect=(endpoint,)))
        app = UiApp(rig, session, UiOptions(port=free_tcp_port()))
        if True:
            op = app.operators[0]
            assert wait_for(lambda: obs.status is not None and not obs.status.pairs[0].gated_off, 20), (
                obs.status,
                "\n".join(demo.lines[-20:]),
            )
            assert wait_for(lambda: op.visible and "leader" in obs.worlds, 10), "operator never shown"
            assert op.handle is not None and op.handle.visible
            q0 = np.array(obs.worlds["leader"].q_rad)
            ee0 = op.ee.position(q0)
            # Drag the handle 6 cm sideways (+y): the spring turns the waist (joint1) positive.
            target = ee0 + np.array([0.0, 0.06, 0.0])
            op.drag_to(target)
            assert np.linalg.norm(op.force_n) > 1.0
            assert op.damping_n_m_s_per_rad[1] > 0.0  # the hand damps while it drags
            assert wait_for(lambda: obs.worlds["leader"].q_rad[0] > q0[0] + 0.1, 10), (
                f"the leader did not turn: {obs.worlds['leader'].q_rad} (force {op.force_n})"
            )
            assert abs(obs.worlds["leader"].external_torque_n_m[0]) > 0.0 or obs.worlds["leader"].q_rad[0] > q0[0] + 0.1
            # The end effector approaches the handle; the follower follows the leader.
            assert wait_for(
                lambda: (
                    np.linalg.norm(op.ee.position(obs.worlds["leader"].q_rad) - target)
                    < 0.5 * np.linalg.norm(ee0 - target)
                ),
                10,
            )
            assert wait_for(lambda: abs(obs.worlds["follower"].q_rad[0] - obs.worlds["leader"].q_rad[0]) < 0.1, 10)
            # Release: the handle snaps back and the operator's torque goes to zero.
            op.drag_to(target, end=True)
            assert wait_for(lambda: np.allclose(obs.worlds["leader"].external_torque_n_m, 0.0), 5), obs.worlds[
                "leader"
            ].external_torque_n_m
            assert not op.dragging and np.allclose(op.force_n, 0.0)
            # A torque slider pushes one joint directly.
            op.torques[0].value = 0.2
            assert wait_for(lambda: obs.worlds["leader"].external_torque_n_m[0] == pytest.approx(0.2), 5)
            op.let_go()
            assert wait_for(lambda: np.allclose(obs.worlds["leader"].external_torque_n_m, 0.0), 5)
    finally:
        if app is not None:
            app.close()
        if session is not None:
            session.close()
        if obs is not None:
            obs.close()
        demo.stop(timeout_s=20)


def test_the_test_config_is_the_omx_layout():
    rig = load_rig(OMX)
    for arm in ("leader", "follower"):
        cfg = rig.arm(arm)
        assert cfg.joint_names == JOINTS
        assert [j.dxl_id for j in cfg.bus.joints] == [11, 12, 13, 14, 15]
        assert {j.model for j in cfg.bus.joints} == {"XM430-W350"}
        assert cfg.sim.world == "urdf_arm"
    assert rig.pairs[0].feedforward
