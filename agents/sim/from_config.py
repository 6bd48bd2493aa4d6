"""Build the emulated bus of one arm of a rig config: servos, world and operator.

The servos are the arm's ``bus.joints`` (same IDs and models as the real arm),
the world is the arm's ``sim`` table: the paper's single link (with its
obstacle) or the arm's URDF through pinocchio. Joint ``k`` of the bus drives
joint ``k`` of the world; emulated rigs use zero offsets and positive signs,
so the world's angles are the joint angles the agent reports.
"""

from __future__ import annotations

from typing import Any

import msgspec

from agents.config import ArmConfig, RigConfig
from agents.errors import ConfigError
from agents.sim.emulator import Emulator, ServoSpec
from agents.sim.single_link import SingleLinkWorld
from agents.sim.urdf_arm import UrdfArmWorld
from agents.sim.world import World
from agents.sim.world_config import UrdfArmConfig


def build_world(rig: RigConfig, arm_name: str) -> World:
    arm = rig.arm(arm_name)
    sim = arm.sim
    if sim.world == "single_link":
        cfg = sim.single_link
        if cfg.n_links != arm.n_joints:
            cfg = msgspec.structs.replace(cfg, n_links=arm.n_joints)
        return SingleLinkWorld(cfg)
    if arm.urdf is None:
        raise ConfigError(f"{rig.path}: arms.{arm_name}.sim.world = 'urdf_arm' needs arms.{arm_name}.urdf")
    world = UrdfArmWorld(rig.resolve(arm.urdf), sim.urdf_arm or UrdfArmConfig())
    missing = [n for n in arm.joint_names if n not in world.joint_names]
    if missing:
        raise ConfigError(
            f"{rig.path}: arms.{arm_name}.bus.joints: {missing} are not joints of "
            f"{arm.urdf}; its joints are {world.joint_names}"
        )
    return world


def servo_specs(rig: RigConfig, arm_name: str, world: World) -> list[ServoSpec]:
    arm: ArmConfig = rig.arm(arm_name)
    names = getattr(world, "joint_names", None)
    specs = []
    for k, j in enumerate(arm.bus.joints):
        if j.offset_rad != 0.0 or j.sign != 1:
            raise ConfigError(
                f"{rig.path}: arms.{arm_name}.bus.joints[{k}] ({j.name}): an emulated arm "
                "needs offset_rad = 0 and sign = 1 (the world's angles are the joint angles)"
            )
        index = names.index(j.name) if names and j.name in names else k
        specs.append(ServoSpec(dxl_id=j.dxl_id, model=j.model, joint_index=index, servos=j.servos))
    return specs


def build_emulator(rig: RigConfig, arm_name: str, **overrides) -> Emulator:
    """The emulated bus of ``arm_name``; ``overrides`` go to :class:`Emulator` (e.g. clock)."""
    arm = rig.arm(arm_name)
    world = build_world(rig, arm_name)
    kwargs: dict[str, Any] = {
        "baud_rate_bps": arm.bus.baud_rate_bps,
        "wire_timing": arm.sim.wire_timing,
        "edge_rate_hz": arm.sim.edge_rate_hz,
    }
    kwargs.update(overrides)
    emu = Emulator(servo_specs(rig, arm_name, world), world=world, **kwargs)
    op = arm.sim.operator
    if op.torque_n_m and op.start_s <= 0.0:
        for j, tau in zip(arm.bus.joints, op.torque_n_m):
            emu.set_external_torque(j.dxl_id, tau)
    return emu
