"""UrdfArmWorld: pinocchio dynamics of the test arms (gravity, friction, stops, contact, J^T forces)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from agents.errors import ConfigError, IgbtError
from agents.sim.urdf_arm import UrdfArmWorld
from agents.sim.world_config import CollisionSphereConfig, FrictionConfig, ObstacleConfig, UrdfArmConfig

DATA = Path(__file__).parent / "data"
ONE = DATA / "one_link.urdf"
TWO = DATA / "two_link_planar.urdf"
SIX = DATA / "six_dof_arm.urdf"

# one_link.urdf: a 60 g bar, COM 6 cm from a vertical axis; inertia about the axis:
ONE_LINK_INERTIA = 7.4e-5 + 0.06 * 0.06**2
NO_GRAVITY = (0.0, 0.0, 0.0)


def run(world: UrdfArmWorld, motor: np.ndarray | float, dt_s: float, seconds: float) -> None:
    tau = np.broadcast_to(np.asarray(motor, dtype=np.float64), (world.n_joints,))
    for _ in range(round(seconds / dt_s)):
        world.step(tau, dt_s)


# -- loading --------------------------------------------------------------------------
def test_loads_from_a_path_and_from_a_string_in_pinocchio_order() -> None:
    from_path = UrdfArmWorld(SIX)
    from_text = UrdfArmWorld(SIX.read_text())
    expected = ["base_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch", "wrist_roll", "gripper_yaw"]
    assert from_path.joint_names == expected == from_text.joint_names
    assert from_path.n_joints == 6
    assert from_path.lower_limit_rad[1] == -1.8 and from_path.upper_limit_rad[2] == 2.0
    assert "ee_link" in from_path.collision_frames and "base_link" not in from_path.collision_frames


def test_bad_urdf_sources_raise_config_errors_that_say_what_to_do() -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        UrdfArmWorld(DATA / "no_such_arm.urdf")
    with pytest.raises(ConfigError, match="could not parse"):
        UrdfArmWorld("<robot name='x'><link name='a'></robot>")
    continuous = ONE.read_text().replace('type="revolute"', 'type="continuous"')
    with pytest.raises(ConfigError, match="make a continuous joint revolute"):
        UrdfArmWorld(continuous)
    with pytest.raises(ConfigError, match="one per joint"):
        UrdfArmWorld(TWO, UrdfArmConfig(armature_kg_m2=[0.1, 0.1, 0.1]))


def test_unknown_frame_and_joint_names_list_the_valid_ones() -> None:
    world = UrdfArmWorld(TWO)
    with pytest.raises(IgbtError, match=r"valid frames: .*'tip'"):
        world.set_operator_force("hand", (1.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="valid joints: \\['shoulder', 'elbow'\\]"):
        UrdfArmWorld(TWO, UrdfArmConfig(obstacles=[ObstacleConfig(kind="joint_stop", joint="wrist")]))


def test_frame_position_is_forward_kinematics() -> None:
    world = UrdfArmWorld(TWO)
    assert world.frame_position("tip") == pytest.approx([0.35, 0.0, 0.0])
    # +pi/2 about y turns +x into -z.
    assert world.frame_position("tip", np.array([math.pi / 2, 0.0])) == pytest.approx([0.0, 0.0, -0.35], abs=1e-12)
    assert world.frame_position("tip", np.array([0.0, math.pi / 2])) == pytest.approx([0.2, 0.0, -0.15], abs=1e-12)


# -- gravity ---------------------------------------------------------------------------
def test_gravity_torque_of_the_horizontal_two_link_arm() -> None:
    world = UrdfArmWorld(TWO)
    g = world.gravity_torque_n_m(np.zeros(2))
    # Holding torque: links pull towards +q (down); shoulder carries both links.
    assert g[0] == pytest.approx(-(0.3 * 0.1 + 0.2 * 0.275) * 9.81, rel=1e-9)
    assert g[1] == pytest.approx(-(0.2 * 0.075) * 9.81, rel=1e-9)


@pytest.mark.parametrize("urdf", [TWO, SIX])
def test_motor_torque_equal_to_gravity_torque_holds_the_arm(urdf: Path) -> None:
    world = UrdfArmWorld(urdf)
    q0 = np.linspace(0.3, -0.4, world.n_joints)
    world.reset(q0)
    for _ in range(1000):
        world.step(world.gravity_torque_n_m(), 5e-4)
    assert np.max(np.abs(world.q_rad - q0)) < 1e-6


@pytest.mark.parametrize("urdf", [TWO, SIX])
def test_without_gravity_compensation_the_arm_falls(urdf: Path) -> None:
    world = UrdfArmWorld(urdf)
    q0 = np.linspace(0.3, -0.4, world.n_joints)
    world.reset(q0)
    mass = pin.crba(world.model, world.model.createData(), q0)
    mass = np.triu(mass) + np.triu(mass, 1).T
    expected_ddq = np.linalg.solve(mass, -world.gravity_torque_n_m())
    t = 0.02
    run(world, 0.0, 1e-4, t)
    moved = world.q_rad - q0
    assert np.linalg.norm(moved) > 1e-3
    # Starting from rest, q - q0 ~ ddq t^2 / 2 with ddq = -M^-1 g(q0).
    assert moved == pytest.approx(0.5 * expected_ddq * t**2, rel=0.05, abs=2e-5)


def test_energy_does_not_blow_up_without_damping() -> None:
    world = UrdfArmWorld(TWO, UrdfArmConfig(joint_limits=False))
    world.reset(np.array([0.0, -0.5]))
    e0 = world.mechanical_energy_j()
    scale = 0.5 * 9.81 * 0.35  # m g L: the energy a full swing exchanges
    worst = 0.0
    for i in range(4000):
        world.step(np.zeros(2), 5e-4)
        if i % 20 == 0:
            worst = max(worst, abs(world.mechanical_energy_j() - e0))
    assert worst < 0.02 * scale
    assert np.max(np.abs(world.q_rad)) > 0.5  # it swung


# -- inertia and friction ----------------------------------------------------------------
def test_armature_adds_reflected_inertia() -> None:
    plain = UrdfArmWorld(ONE)
    heavy = UrdfArmWorld(ONE, UrdfArmConfig(armature_kg_m2=1e-3))
    run(plain, 0.01, 1e-4, 0.1)
    run(heavy, 0.01, 1e-4, 0.1)
    assert plain.dq_rad_s[0] == pytest.approx(0.01 * 0.1 / ONE_LINK_INERTIA, rel=1e-6)
    assert heavy.dq_rad_s[0] == pytest.approx(0.01 * 0.1 / (ONE_LINK_INERTIA + 1e-3), rel=1e-6)


def test_viscous_friction_gives_the_terminal_speed() -> None:
    world = UrdfArmWorld(ONE, UrdfArmConfig(friction=FrictionConfig(viscous_n_m_s_per_rad=0.01)))
    run(world, 0.02, 1e-3, 0.5)
    assert world.dq_rad_s[0] == pytest.approx(2.0, rel=1e-4)


def test_coulomb_friction_holds_below_and_slips_above_its_level() -> None:
    cfg = UrdfArmConfig(friction=FrictionConfig(coulomb_n_m=0.03, stiction_velocity_rad_s=1e-3))
    held = UrdfArmWorld(ONE, cfg)
    run(held, 0.02, 1e-3, 0.5)
    assert abs(held.q_rad[0]) < 1e-3
    slipping = UrdfArmWorld(ONE, cfg)
    run(slipping, 0.05, 1e-4, 0.1)
    assert slipping.dq_rad_s[0] == pytest.approx(0.02 * 0.1 / ONE_LINK_INERTIA, rel=1e-2)


def test_coulomb_friction_holds_a_loaded_arm_against_gravity() -> None:
    world = UrdfArmWorld(TWO, UrdfArmConfig(friction=FrictionConfig(coulomb_n_m=[1.0, 0.5])))
    world.reset(np.array([0.2, 0.3]))
    run(world, 0.0, 5e-4, 0.5)
    assert np.max(np.abs(world.q_rad - [0.2, 0.3])) < 1e-3


# -- joint limits -------------------------------------------------------------------------
def test_joint_limit_stops_motion_and_reports_its_torque() -> None:
    cfg = UrdfArmConfig(limit_stiffness_n_m_per_rad=500.0, friction=FrictionConfig(viscous_n_m_s_per_rad=0.005))
    world = UrdfArmWorld(ONE, cfg)
    run(world, 0.5, 5e-4, 2.0)
    assert world.q_rad[0] == pytest.approx(2.5 + 0.5 / 500.0, abs=1e-5)
    assert abs(world.dq_rad_s[0]) < 1e-5
    assert world.limit_torque_n_m()[0] == pytest.approx(-0.5, rel=1e-4)
    assert world.contact_torque_n_m()[0] == 0.0  # a limit is not an obstacle


def test_joint_limits_can_be_switched_off() -> None:
    world = UrdfArmWorld(ONE, UrdfArmConfig(joint_limits=False))
    run(world, 0.5, 1e-3, 0.3)
    assert world.q_rad[0] > 2.6


def test_arm_falling_onto_a_limit_comes_to_rest_there() -> None:
    friction = FrictionConfig(viscous_n_m_s_per_rad=[0.05, 0.02])
    world = UrdfArmWorld(TWO, UrdfArmConfig(friction=friction, limit_stiffness_n_m_per_rad=500.0))
    world.reset(np.array([-2.2, 0.0]))  # leaning back past the vertical: falls onto the -2.5 stop
    run(world, 0.0, 5e-4, 3.0)
    assert world.q_rad[0] == pytest.approx(-2.5, abs=5e-3)
    assert np.max(np.abs(world.dq_rad_s)) < 1e-3
    assert world.limit_torque_n_m()[0] > 0.3  # the stop carries the arm
    balance = world.limit_torque_n_m() - world.gravity_torque_n_m()
    assert np.max(np.abs(balance)) < 1e-3


# -- obstacles ---------------------------------------------------------------------------------
def _wall(kind: str) -> ObstacleConfig:
    """Solid region y > 0.06 m near the one-link tip's path (a circle of 0.12 m in z = 0.05)."""
    if kind == "plane":
        return ObstacleConfig(kind="plane", point_m=(0.0, 0.06, 0.0), normal=(0.0, -1.0, 0.0))
    if kind == "box":
        return ObstacleConfig(kind="box", center_m=(0.1, 0.16, 0.05), half_extents_m=(0.1, 0.1, 0.1))
    return ObstacleConfig(kind="sphere", center_m=(0.1, 1.06, 0.05), radius_m=1.0)


@pytest.mark.parametrize("kind", ["plane", "box", "sphere"])
def test_obstacle_stops_the_link_and_balances_a_constant_push(kind: str) -> None:
    world = UrdfArmWorld(
        ONE, UrdfArmConfig(obstacles=[_wall(kind)], friction=FrictionConfig(viscous_n_m_s_per_rad=0.002))
    )
    push = 0.05
    run(world, push, 5e-4, 1.5)
    q = world.q_rad[0]
    assert abs(world.dq_rad_s[0]) < 1e-5
    assert math.asin(0.04 / 0.12) < q < math.asin(0.04 / 0.12) + 0.02  # at the wall, barely inside
    assert world.contact_torque_n_m()[0] == pytest.approx(-push, rel=2e-3)
    tip = world.collision_frames.index("tip")
    force = world.contact_force_n()[tip]
    assert force[1] < 0.0
    assert np.linalg.norm(force) == pytest.approx(push / (0.12 * math.cos(q)), rel=0.05)


def test_sphere_offset_on_a_link_acts_like_a_sphere_at_the_tip() -> None:
    spheres = [CollisionSphereConfig(frame="link1", offset_m=(0.12, 0.0, 0.0), radius_m=0.02)]
    world = UrdfArmWorld(ONE, UrdfArmConfig(obstacles=[_wall("plane")], collision_spheres=spheres))
    run(world, 0.05, 5e-4, 1.5)
    assert world.contact_torque_n_m()[0] == pytest.approx(-0.05, rel=2e-3)
    assert world.q_rad[0] == pytest.approx(math.asin(0.04 / 0.12), abs=0.02)


def test_joint_stop_obstacle_counts_as_contact() -> None:
    stop = ObstacleConfig(kind="joint_stop", joint="joint1", angle_rad=-0.4, side="lower", stiffness_n_m_per_rad=200.0)
    world = UrdfArmWorld(ONE, UrdfArmConfig(obstacles=[stop], friction=FrictionConfig(viscous_n_m_s_per_rad=0.005)))
    run(world, -0.2, 5e-4, 1.5)
    assert world.q_rad[0] == pytest.approx(-0.4 - 0.2 / 200.0, abs=1e-5)
    assert world.contact_torque_n_m()[0] == pytest.approx(0.2, rel=1e-4)
    assert world.limit_torque_n_m()[0] == 0.0


@pytest.mark.parametrize("viscous", [0.02, 0.0])
def test_six_dof_arm_dropped_on_a_table_is_stable_at_the_default_stiffness(viscous: float) -> None:
    table = ObstacleConfig(kind="plane", point_m=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    cfg = UrdfArmConfig(obstacles=[table], friction=FrictionConfig(viscous_n_m_s_per_rad=viscous))
    world = UrdfArmWorld(SIX, cfg)
    world.reset(np.array([0.0, 0.3, -0.3, 0.0, 0.0, 0.0]))  # forearm 29 cm above the table
    e0 = world.mechanical_energy_j()
    deepest = 0.0
    for i in range(5000):
        world.step(np.zeros(6), 5e-4)
        if i % 5 == 0:
            heights = [world.frame_position(name)[2] for name in world.collision_frames]
            deepest = max(deepest, 0.02 - min(heights))
    assert np.all(np.isfinite(world.q_rad))
    assert np.max(np.abs(world.dq_rad_s)) < 1e-3  # came to rest
    assert deepest < 0.01  # the 1.3 J impact sank no sphere more than 1 cm into the table
    assert world.mechanical_energy_j() < e0 - 1.0
    # At rest, table and limits carry the arm's weight: their torques balance gravity.
    balance = world.contact_torque_n_m() + world.limit_torque_n_m() - world.gravity_torque_n_m()
    assert np.max(np.abs(balance)) < 1e-3
    assert np.sum(world.contact_force_n()[:, 2]) > 0.5  # the table is really holding it


def test_contact_never_pulls_the_arm_back() -> None:
    # Table 19 mm below the horizontal arm: every 20 mm sphere on it is 1 mm deep.
    table = ObstacleConfig(kind="plane", point_m=(0.0, 0.0, -0.019), normal=(0.0, 0.0, 1.0))
    cfg = UrdfArmConfig(obstacles=[table], gravity_m_s2=NO_GRAVITY, joint_limits=False)
    lifting = UrdfArmWorld(TWO, cfg)
    lifting.reset(np.zeros(2), np.array([-5.0, 0.0]))  # tip rising at 1.75 m/s: the damper would pull
    lifting.step(np.zeros(2), 5e-4)
    tip = lifting.collision_frames.index("tip")
    assert lifting.contact_force_n()[tip, 2] == 0.0
    assert np.all(lifting.contact_force_n()[:, 2] >= 0.0)
    assert lifting.contact_torque_n_m()[0] == 0.0  # the sphere on the shoulder axis pushes, to no torque
    pressing = UrdfArmWorld(TWO, cfg)
    pressing.reset(np.zeros(2), np.array([5.0, 0.0]))
    pressing.step(np.zeros(2), 5e-4)
    assert pressing.contact_force_n()[tip, 2] == pytest.approx(
        table.stiffness_n_per_m * 0.001 + table.damping_n_s_per_m * 1.75, rel=1e-6
    )


# -- operator force ------------------------------------------------------------------------------
def test_operator_force_maps_through_the_jacobian_transpose_at_equilibrium() -> None:
    world = UrdfArmWorld(TWO, UrdfArmConfig(gravity_m_s2=NO_GRAVITY))
    q_ref = np.array([0.4, 0.6])
    world.reset(q_ref)
    kp, kd = 5.0, 0.2  # the servos as joint springs
    force = np.array([1.0, 0.0, -0.5])
    world.set_operator_force("tip", force)
    for _ in range(6000):
        world.step(-kp * (world.q_rad - q_ref) - kd * world.dq_rad_s, 5e-4)
    assert np.max(np.abs(world.dq_rad_s)) < 1e-6
    expected = world.frame_jacobian("tip")[:3].T @ force
    assert kp * (world.q_rad - q_ref) == pytest.approx(expected, rel=1e-6, abs=1e-9)
    assert np.max(np.abs(expected)) > 0.05  # the force did something measurable


def test_zero_operator_force_removes_it() -> None:
    pushed = UrdfArmWorld(ONE)
    pushed.set_operator_force("tip", (0.0, 1.0, 0.0))
    pushed.set_operator_force("tip", (0.0, 0.0, 0.0))
    run(pushed, 0.0, 1e-3, 0.1)
    assert pushed.q_rad[0] == 0.0
    pushed.set_operator_force("tip", (0.0, 1.0, 0.0))  # +y at the tip of a bar along +x: +z torque
    run(pushed, 0.0, 1e-3, 0.1)
    assert pushed.q_rad[0] > 0.0


# -- caches and shortcuts must not change the physics ------------------------------------------------
def test_skipping_far_contact_checks_is_exact() -> None:
    table = ObstacleConfig(kind="plane", point_m=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    cfg = UrdfArmConfig(obstacles=[table])
    fast, exhaustive = UrdfArmWorld(SIX, cfg), UrdfArmWorld(SIX, cfg)
    exhaustive._lever_m = math.inf
    for world in (fast, exhaustive):
        world.reset(np.array([0.0, 0.3, -0.3, 0.0, 0.0, 0.0]), np.array([1.0, 2.0, -1.0, 3.0, 0.0, 0.0]))
        run(world, 0.0, 5e-4, 0.6)
    assert np.sum(exhaustive.contact_force_n()) > 0.0  # it did land on the table
    assert np.array_equal(fast.q_rad, exhaustive.q_rad)
    assert np.array_equal(fast.contact_force_n(), exhaustive.contact_force_n())


def test_contact_is_found_after_the_state_is_written_directly() -> None:
    table = ObstacleConfig(kind="plane", point_m=(0.0, 0.0, -0.05), normal=(0.0, 0.0, 1.0))
    world = UrdfArmWorld(TWO, UrdfArmConfig(obstacles=[table], gravity_m_s2=NO_GRAVITY))
    world.reset(np.array([-1.0, 0.0]))  # arm raised high above the table
    run(world, 0.0, 5e-4, 0.01)
    assert np.all(world.contact_force_n() == 0.0)
    world.q_rad[:] = [0.3, 0.0]  # teleported into the table, bypassing reset()
    world.step(np.zeros(2), 5e-4)
    assert world.contact_force_n()[:, 2].max() > 0.0


def test_changing_the_step_size_uses_the_new_step() -> None:
    cfg = UrdfArmConfig(friction=FrictionConfig(viscous_n_m_s_per_rad=0.02))
    seasoned, fresh = UrdfArmWorld(TWO, cfg), UrdfArmWorld(TWO, cfg)
    run(seasoned, 0.0, 1e-3, 0.05)  # caches built for dt = 1e-3
    state = (np.array([0.3, -0.2]), np.array([1.0, -2.0]))
    for world in (seasoned, fresh):
        world.reset(*state)
        world.step(np.zeros(2), 1e-4)
    assert np.array_equal(seasoned.q_rad, fresh.q_rad)
    assert np.array_equal(seasoned.dq_rad_s, fresh.dq_rad_s)
