"""The virtual operator's hand (agents/sim/hand.py) inside the worlds' step, and through the emulator."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from agents.errors import IgbtError
from agents.sim.emulator import Emulator, ServoSpec
from agents.sim.hand import Hand
from agents.sim.single_link import SingleLinkWorld
from agents.sim.urdf_arm import UrdfArmWorld
from agents.sim.world_config import FrictionConfig, SingleLinkConfig, UrdfArmConfig

TWO = Path(__file__).parent / "data" / "two_link_planar.urdf"


def light_link() -> SingleLinkWorld:
    """A light link (0.3 g*m^2) without friction: a stiff hand's damping is hard on it."""
    return SingleLinkWorld(
        SingleLinkConfig(link_inertia_kg_m2=1e-4, rotor_inertia_kg_m2=2e-4, friction=FrictionConfig())
    )


def test_the_grip_holds_its_pose_against_a_push_with_its_stiffness() -> None:
    world = light_link()
    world.hand.grip([0.2], [4.0], [0.5])
    world.external_torque_n_m[:] = 0.1
    for _ in range(2000):
        world.step(np.zeros(1), 2e-3)
    assert world.q_rad[0] == pytest.approx(0.2 + 0.1 / 4.0, abs=1e-4)  # K (hold - q) balances the push
    assert abs(world.dq_rad_s[0]) < 1e-6


def test_a_stiff_damper_on_a_light_link_is_stable_at_a_coarse_step() -> None:
    """D dt / J = 6 * 2e-3 / 3e-4 = 40: explicit, this diverges at once; implicit, it only damps."""
    world = light_link()
    world.reset(0.0, dq_rad_s=5.0)
    world.hand.grip([0.0], [0.0], [6.0])
    speeds = []
    for _ in range(50):
        world.step(np.zeros(1), 2e-3)
        speeds.append(abs(world.dq_rad_s[0]))
    assert all(b <= a for a, b in itertools.pairwise(speeds)) and speeds[-1] < 1e-3


def test_the_spring_is_clipped_and_release_lets_go() -> None:
    world = light_link()
    world.hand.grip([1.0], [10.0], [0.0], [0.05])
    world.step(np.zeros(1), 1e-3)
    assert world.hand.spring_torque_n_m[0] == pytest.approx(0.05)
    world.hand.release()
    world.reset(0.0)
    world.step(np.zeros(1), 1e-3)
    assert world.q_rad[0] == 0.0 and not world.hand.active


def test_the_urdf_world_grips_every_joint_with_gravity_on() -> None:
    world = UrdfArmWorld(TWO, UrdfArmConfig(armature_kg_m2=1e-4))
    target = np.array([0.3, -0.4])
    world.hand.grip(target, [200.0, 200.0], [2.0, 2.0])
    for _ in range(4000):
        world.step(world.gravity_torque_n_m(target), 5e-4)  # the motors carry the arm, the hand places it
    assert np.allclose(world.q_rad, target, atol=2e-3)
    assert np.abs(world.dq_rad_s).max() < 1e-3


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (
            {"hold_q_rad": [0.0, 0.0], "stiffness_n_m_per_rad": [1.0], "damping_n_m_s_per_rad": [0.0]},
            "one number per joint",
        ),
        ({"hold_q_rad": [0.0], "stiffness_n_m_per_rad": [-1.0], "damping_n_m_s_per_rad": [0.0]}, ">= 0"),
        ({"hold_q_rad": [float("nan")], "stiffness_n_m_per_rad": [1.0], "damping_n_m_s_per_rad": [0.0]}, "finite"),
    ],
)
def test_bad_grips_say_what_is_wrong(kwargs, words) -> None:
    with pytest.raises(IgbtError, match=words):
        Hand(1).grip(**kwargs)


def test_the_emulator_maps_the_grip_by_servo_id_to_world_joints() -> None:
    """Servo 7 drives world joint 0 and servo 3 joint 1: values come in the order of the IDs given."""
    world = SingleLinkWorld(SingleLinkConfig(n_links=2))
    specs = [ServoSpec(dxl_id=7, joint_index=0), ServoSpec(dxl_id=3, joint_index=1)]
    with Emulator(specs, world=world, clock="manual") as emu:
        emu.grip([3, 7], [0.5, -0.25], [2.0, 0.0], [0.1, 0.3])
        assert world.hand.hold_q_rad.tolist() == [-0.25, 0.5]
        assert world.hand.stiffness_n_m_per_rad.tolist() == [0.0, 2.0]
        assert world.hand.damping_n_m_s_per_rad.tolist() == [0.3, 0.1]
        emu.grip([3, 7], None, None, None)
        assert not world.hand.active
        with pytest.raises(IgbtError, match="no servo with ID 9"):
            emu.grip([9, 7], [0.0, 0.0], [1.0, 1.0], [0.0, 0.0])
