"""server/contact.py: the end-effector force from currents, on the shipped URDFs through pinocchio.

A known force is mapped to joint torques with the same Jacobian (``tau = -J_v^T F``) and the
estimator must give it back; the torques the emulator's own URDF world computes for a force at
the end effector (agents/sim/urdf_arm.py, a second pinocchio model of the file) must give it
back too; singular poses must stay bounded. The end-to-end comparison with the emulator's
ground truth is tests/test_contact_emulated.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.dynamixel.table import get_model
from agents.errors import ConfigError
from agents.sim.serve_arm import contact_force
from agents.sim.urdf_arm import UrdfArmWorld
from agents.sim.world_config import CollisionSphereConfig, FrictionConfig, ObstacleConfig, UrdfArmConfig
from server.contact import DAMPING_M, ContactEstimator, estimate_force, force_from_torque
from server.gravity import GravityModel

URDF = Path(__file__).resolve().parent.parent / "configs" / "urdf"
OMX_JOINTS = ["joint1", "joint2", "joint3", "joint4", "gripper"]
KT = get_model("XM430-W350").torque_constant_n_m_per_a


@pytest.fixture(scope="module")
def omx() -> ContactEstimator:
    return ContactEstimator(str(URDF / "openmanipulator_x.urdf"), OMX_JOINTS, ["XM430-W350"] * 5)


POSE = np.array([0.3, 0.4, -0.6, 0.5, 0.0])


def currents_for(est: ContactEstimator, q: np.ndarray, force: np.ndarray, ff: np.ndarray) -> np.ndarray:
    """The currents a static arm draws when the environment pushes its end effector with ``force``."""
    tau_push = -est.jacobian(q).T @ force
    return ff + tau_push / est.kt


def test_a_known_force_comes_back_from_the_currents_it_causes(omx):
    ff = np.array([0.0, 0.12, -0.05, 0.03, 0.0])
    for force in (np.array([0.0, 0.0, 2.0]), np.array([-1.5, 0.7, 0.3]), np.array([0.2, -3.0, -1.0])):
        got = omx.estimate_force(POSE, currents_for(omx, POSE, force, ff), ff)
        # Damped least squares biases by lambda^2 / sigma^2 along each direction: under 1 % here.
        assert np.linalg.norm(got - force) < 0.01 * np.linalg.norm(force), (got, force)


def test_the_feedforward_is_taken_off_first(omx):
    ff = np.array([0.0, 0.2, -0.1, 0.05, 0.0])
    assert np.allclose(omx.estimate_force(POSE, ff, ff), 0.0)
    assert np.linalg.norm(omx.estimate_force(POSE, ff, np.zeros(5))) > 0.5  # ignoring it reads a force


def test_torques_from_the_emulators_own_world_give_its_force_back(omx):
    """The emulator's world (its own pinocchio model of the URDF) says what a force at ee_link does
    to the joints; the estimator, a separate model of the file, inverts it."""
    world = UrdfArmWorld(URDF / "openmanipulator_x.urdf")
    force = np.array([0.8, -0.4, 1.6])
    jac = world.frame_jacobian("ee_link", POSE)[:3]
    tau_on_arm = jac.T @ force  # what urdf_arm.step adds for an operator force at the frame
    current = -tau_on_arm / KT  # a static arm's motors hold against it
    got = estimate_force(omx, POSE, current, np.zeros(5))
    assert np.linalg.norm(got - force) < 0.01 * np.linalg.norm(force), got


def test_the_position_is_the_emulators_frame_position(omx):
    world = UrdfArmWorld(URDF / "openmanipulator_x.urdf")
    assert np.allclose(omx.position_m(POSE), world.frame_position("ee_link", POSE), atol=1e-9)
    assert omx.frame_name == "ee_link"


def test_a_singular_pose_stays_bounded(omx):
    """Folded so that the tip sits on joint1's axis, the arm cannot move its tip (nor sense a
    force) along one direction. Damped least squares reads a bounded, small force there instead
    of dividing by ~0, and still reads the directions it can sense."""
    q = np.array([0.0, 0.9, 1.15, 0.0, 0.0])
    jac = omx.jacobian(q)
    u, sigma, _ = np.linalg.svd(jac)
    assert sigma[-1] < 1e-3  # singular: under a millimetre per radian
    blind = u[:, -1]
    tau = -jac.T @ blind  # the (tiny) torques a 1 N push along it causes, plus sensor noise:
    tau += np.array([0.002, -0.002, 0.002, -0.002, 0.0])
    got = force_from_torque(jac, tau)
    assert np.all(np.isfinite(got))
    assert np.linalg.norm(got) <= np.linalg.norm(tau) / (2 * DAMPING_M) + 1e-9
    assert np.linalg.norm(got) < 0.5  # 2 mN*m of noise stays a fraction of a newton
    seen = u[:, 0]  # the best-sensed direction reads 1 N as 1 N
    assert force_from_torque(jac, -jac.T @ seen) @ seen == pytest.approx(1.0, rel=0.01)
    exact = np.linalg.pinv(jac.T) @ (-tau)
    assert np.linalg.norm(exact) > 5 * np.linalg.norm(got)  # what plain least squares would read


def test_a_one_joint_arm_senses_only_its_motion_direction():
    """The xm430 link: one joint about z, so only the tangential force at the tip shows. A push
    along the bar, or along the axis, reads zero; the estimate is the tangential part alone."""
    est = ContactEstimator(str(URDF / "xm430_link.urdf"), ["joint1"], ["XM430-W350"])
    q = np.array([0.4])
    jac = est.jacobian(q)
    tangent = jac[:, 0] / np.linalg.norm(jac[:, 0])
    force = np.array([0.3, -0.8, 0.5])
    got = force_from_torque(jac, -jac.T @ force)
    assert np.allclose(got, (force @ tangent) * tangent, rtol=0.01, atol=1e-3)
    across = np.cross(tangent, [0.3, 0.2, 0.9])  # along the bar or the axis: no torque on the joint
    assert np.linalg.norm(force_from_torque(jac, -jac.T @ across)) < 1e-9


def test_a_wrong_frame_or_joint_names_the_valid_ones():
    with pytest.raises(ConfigError, match="valid frames"):
        ContactEstimator(str(URDF / "xm430_link.urdf"), ["joint1"], ["XM430-W350"], ee_frame="nope")
    with pytest.raises(ConfigError, match="not in the URDF"):
        ContactEstimator(str(URDF / "xm430_link.urdf"), ["elbow"], ["XM430-W350"])


def test_a_resting_push_on_the_emulators_table_is_read_back():
    """Physics level: the emulator's URDF world (agents/sim/urdf_arm.py) with a table under the
    gripper tip; the motors hold gravity and press the tip down with 2 N. At rest the world's own
    contact force (what `igbt emulate` publishes as ground truth, agents/sim/serve_arm.py) and the
    estimate from the currents (motor torque / kt) and the gravity feedforward agree."""
    q0 = np.array([0.2, 0.3, 0.0, 1.2, 0.0])
    probe = UrdfArmWorld(URDF / "openmanipulator_x.urdf")
    tip_z = probe.frame_position("ee_link", q0)[2]
    table = ObstacleConfig(kind="plane", point_m=(0.0, 0.0, tip_z - 0.0195), normal=(0.0, 0.0, 1.0))
    cfg = UrdfArmConfig(
        obstacles=[table],
        collision_spheres=[CollisionSphereConfig(frame="ee_link", radius_m=0.02)],
        friction=FrictionConfig(viscous_n_m_s_per_rad=0.3),
        armature_kg_m2=4.0e-4,
    )
    world = UrdfArmWorld(URDF / "openmanipulator_x.urdf", cfg)
    world.reset(q0)
    press = np.array([0.0, 0.0, -2.0])  # the force the tip presses the table with
    tau_motor = world.gravity_torque_n_m(q0) + world.frame_jacobian("ee_link", q0)[:3].T @ press
    for _ in range(1000):  # 0.5 s
        world.step(tau_motor, 5e-4)
    assert np.max(np.abs(world.dq_rad_s)) < 1e-2  # at rest
    truth, frame = contact_force(world)
    assert frame == "ee_link"
    assert truth[2] == pytest.approx(2.0, rel=0.05)  # the table holds the push
    gravity = GravityModel(str(URDF / "openmanipulator_x.urdf"), OMX_JOINTS, ["XM430-W350"] * 5)
    est = ContactEstimator(str(URDF / "openmanipulator_x.urdf"), OMX_JOINTS, ["XM430-W350"] * 5)
    got = est.estimate_force(world.q_rad, tau_motor / KT, gravity.current_a(world.q_rad))
    assert np.linalg.norm(got - np.asarray(truth)) < 0.05 * np.linalg.norm(truth), (got, truth)


def test_a_world_without_cartesian_obstacles_publishes_no_force():
    from agents.sim.single_link import SingleLinkWorld

    assert contact_force(SingleLinkWorld()) == ([], "")
    free = UrdfArmWorld(URDF / "openmanipulator_x.urdf")
    free.step(free.gravity_torque_n_m(), 5e-4)
    assert contact_force(free) == ([0.0, 0.0, 0.0], "")
