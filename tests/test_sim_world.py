"""The World protocol, the shared friction/obstacle config and the obstacle geometry."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from agents.errors import ConfigError, IgbtError
from agents.sim.single_link import SingleLinkWorld
from agents.sim.urdf_arm import UrdfArmWorld
from agents.sim.world import ObstacleGeometry, World, coulomb_damping
from agents.sim.world_config import (
    CollisionSphereConfig,
    FrictionConfig,
    ObstacleConfig,
    SingleLinkConfig,
    UrdfArmConfig,
    per_joint,
)

DATA = Path(__file__).parent / "data"


@pytest.fixture(params=["single_link", "two_link", "six_dof"])
def world(request: pytest.FixtureRequest) -> World:
    if request.param == "single_link":
        return SingleLinkWorld(SingleLinkConfig(n_links=2))
    name = "two_link_planar.urdf" if request.param == "two_link" else "six_dof_arm.urdf"
    return UrdfArmWorld(DATA / name)


def test_worlds_satisfy_the_protocol(world: World) -> None:
    assert isinstance(world, World)
    n = world.n_joints
    for name in ("q_rad", "dq_rad_s", "external_torque_n_m"):
        arr = getattr(world, name)
        assert isinstance(arr, np.ndarray) and arr.shape == (n,) and arr.dtype == np.float64
    assert world.contact_torque_n_m().shape == (n,)
    assert len(world.joint_names) == n  # type: ignore[attr-defined]


def test_step_updates_state_in_place_and_adds_external_torque(world: World) -> None:
    q_ref, dq_ref = world.q_rad, world.dq_rad_s
    q_before = q_ref.copy()
    world.external_torque_n_m[:] = 0.05
    for _ in range(50):
        world.step(np.zeros(world.n_joints), 1e-3)
    assert world.q_rad is q_ref and world.dq_rad_s is dq_ref
    assert np.all(np.isfinite(q_ref))
    assert not np.allclose(q_ref, q_before)


def test_contact_torque_is_a_copy(world: World) -> None:
    world.contact_torque_n_m()[:] = 99.0
    assert not np.any(world.contact_torque_n_m() == 99.0)


def test_per_joint_broadcasts_and_checks_length() -> None:
    assert per_joint(0.5, 3, "x").tolist() == [0.5, 0.5, 0.5]
    assert per_joint([1.0, 2.0], 2, "x").tolist() == [1.0, 2.0]
    with pytest.raises(ConfigError, match="2 entries but the world has 3 joints"):
        per_joint([1.0, 2.0], 3, "friction.coulomb_n_m")
    with pytest.raises(ConfigError, match=">= 0"):
        per_joint([-1.0, 2.0], 2, "x")


def test_friction_config_rejects_bad_values() -> None:
    with pytest.raises(ConfigError, match="stiction_velocity_rad_s"):
        FrictionConfig(stiction_velocity_rad_s=0.0)
    with pytest.raises(ConfigError, match="one per joint"):
        friction = FrictionConfig(coulomb_n_m=[0.1, 0.2, 0.3])
        UrdfArmWorld(DATA / "two_link_planar.urdf", UrdfArmConfig(friction=friction))


def test_coulomb_damping_saturates_inside_the_band_and_when_stopping() -> None:
    fc = np.full(4, 0.2)
    dq = np.array([0.0, 1e-4, 2.0, 0.01])
    ddq = np.array([5.0, 0.0, 100.0, -20.0])  # the last joint is about to stop within the step
    c = coulomb_damping(fc, dq, ddq, 1e-3, 1e-3)
    assert c.tolist() == pytest.approx([200.0, 200.0, 0.2 / 2.1, 200.0])


def test_obstacle_config_validation_names_the_problem() -> None:
    with pytest.raises(ConfigError, match="kind='cone' is not valid"):
        ObstacleConfig(kind="cone")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="normal"):
        ObstacleConfig(kind="plane", normal=(0.0, 0.0, 0.0))
    with pytest.raises(ConfigError, match="radius_m"):
        ObstacleConfig(kind="sphere", radius_m=-1.0)
    with pytest.raises(ConfigError, match="half_extents_m"):
        ObstacleConfig(kind="box", half_extents_m=(0.1, 0.0, 0.1))
    with pytest.raises(ConfigError, match="stiffness_n_per_m"):
        ObstacleConfig(kind="plane", stiffness_n_per_m=-5.0)
    with pytest.raises(ConfigError, match="side"):
        ObstacleConfig(kind="joint_stop", side="left")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="radius_m"):
        CollisionSphereConfig(frame="tip", radius_m=-0.1)


def test_obstacle_config_decodes_from_plain_data() -> None:
    raw = {"kind": "sphere", "center_m": [0.1, 0.0, 0.2], "radius_m": 0.03, "stiffness_n_per_m": 2000.0}
    obs = msgspec.convert(raw, ObstacleConfig)
    assert obs.center_m == (0.1, 0.0, 0.2) and obs.stiffness_n_per_m == 2000.0
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({"kind": "sphere", "centre": [0, 0, 0]}, ObstacleConfig)


def test_plane_penetration_and_normal() -> None:
    geom = ObstacleGeometry(ObstacleConfig(kind="plane", point_m=(0.0, 0.0, 0.1), normal=(0.0, 0.0, 2.0)))
    centers = np.array([[0.0, 0.0, 0.2], [1.0, 2.0, 0.11], [0.0, 0.0, 0.05]])
    depth, normal = geom.penetration(centers, np.full(3, 0.02))
    assert depth == pytest.approx([-0.08, 0.01, 0.07])
    assert np.allclose(normal, [0.0, 0.0, 1.0])


def test_sphere_penetration_points_away_from_the_centre() -> None:
    geom = ObstacleGeometry(ObstacleConfig(kind="sphere", center_m=(1.0, 0.0, 0.0), radius_m=0.1))
    centers = np.array([[1.0, 0.15, 0.0], [1.0, 0.0, 0.5]])
    depth, normal = geom.penetration(centers, np.array([0.1, 0.1]))
    assert depth == pytest.approx([0.05, -0.3])
    assert normal[0] == pytest.approx([0.0, 1.0, 0.0])


def test_box_penetration_outside_and_inside() -> None:
    geom = ObstacleGeometry(ObstacleConfig(kind="box", center_m=(0.0, 0.0, 0.0), half_extents_m=(0.1, 0.2, 0.3)))
    centers = np.array(
        [
            [0.11, 0.0, 0.0],  # 1 cm outside the +x face
            [0.0, 0.0, -0.29],  # inside, 1 cm from the -z face
            [0.5, 0.5, 0.5],  # far away, outside a corner
        ]
    )
    depth, normal = geom.penetration(centers, np.full(3, 0.02))
    assert depth[:2] == pytest.approx([0.01, 0.03])
    assert depth[2] < 0.0
    assert normal[0] == pytest.approx([1.0, 0.0, 0.0])
    assert normal[1] == pytest.approx([0.0, 0.0, -1.0])
    assert np.linalg.norm(normal[2]) == pytest.approx(1.0)


def test_joint_stop_has_no_cartesian_geometry() -> None:
    with pytest.raises(IgbtError, match="joint space"):
        ObstacleGeometry(ObstacleConfig(kind="joint_stop", angle_rad=0.3))
