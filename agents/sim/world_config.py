"""The configs of the emulated worlds, as they appear in rig files: data and its checks only.

Loading a rig config (agents/config.py) imports this module and nothing of the physics
(agents/sim/world.py, single_link.py) or pinocchio (agents/sim/urdf_arm.py), which read
these structs when an emulator builds its world. The friction model, the obstacles and the
stops are described in agents/sim/world.py and docs/emulator.md.
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec
import numpy as np

from agents.errors import ConfigError


def per_joint(value: float | list[float] | np.ndarray, n_joints: int, name: str) -> np.ndarray:
    """Broadcast a scalar or check a per-joint list; finite and >= 0, as a new array."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n_joints, float(arr))
    elif arr.shape != (n_joints,):
        raise ConfigError(
            f"{name} has {arr.size} entries but the world has {n_joints} joints; "
            "give one number for all joints or exactly one per joint"
        )
    else:
        arr = arr.copy()
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise ConfigError(f"{name}={arr.tolist()} must be finite and >= 0")
    return arr


ObstacleKind = Literal["plane", "sphere", "box", "joint_stop"]
StopSide = Literal["upper", "lower"]

DEFAULT_CONTACT_STIFFNESS_N_PER_M = 2.0e4
"""Cartesian penalty stiffness of an obstacle: a 1 kg arm dropped 30 cm onto a table sinks < 6 mm.

Explicit, so bounded by the step: the six_dof_arm test URDF stays stable up to about
1e5 N/m at dt = 5e-4 s and 2e4 N/m at dt = 1e-3 s."""
DEFAULT_CONTACT_DAMPING_N_S_PER_M = 30.0
"""Cartesian penalty damping of an obstacle."""
DEFAULT_STOP_STIFFNESS_N_M_PER_RAD = 500.0
"""Joint-space penalty stiffness of a joint stop (an obstacle at an angle or a URDF limit)."""
DEFAULT_STOP_DAMPING_N_M_S_PER_RAD = 0.5
"""Joint-space penalty damping of a joint stop."""


class FrictionConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Joint friction: viscous plus Coulomb with a stiction band (agents/sim/world.py says how).

    Each coefficient is one number for every joint or a list with one entry per joint.
    """

    viscous_n_m_s_per_rad: float | list[float] = 0.0
    """Viscous coefficient ``D``: torque ``-D * dq``."""
    coulomb_n_m: float | list[float] = 0.0
    """Coulomb (dry) friction magnitude ``Fc``."""
    stiction_velocity_rad_s: float = 1.0e-3
    """Width ``v_s`` of the stiction band; smaller sticks harder (creep <= ``v_s``)."""

    def __post_init__(self) -> None:
        if not (self.stiction_velocity_rad_s > 0.0 and math.isfinite(self.stiction_velocity_rad_s)):
            raise ConfigError(
                f"friction.stiction_velocity_rad_s={self.stiction_velocity_rad_s} must be a finite "
                "number > 0; use e.g. 1e-3"
            )

    def viscous(self, n_joints: int) -> np.ndarray:
        """The viscous coefficients as an array of ``n_joints``."""
        return per_joint(self.viscous_n_m_s_per_rad, n_joints, "friction.viscous_n_m_s_per_rad")

    def coulomb(self, n_joints: int) -> np.ndarray:
        """The Coulomb magnitudes as an array of ``n_joints``."""
        return per_joint(self.coulomb_n_m, n_joints, "friction.coulomb_n_m")


def _vec3(value: tuple[float, float, float] | list[float], name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name}={value!r} must be three finite numbers [x, y, z] in metres")
    return arr


class ObstacleConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A rigid obstacle rendered by a penalty spring-damper.

    ``kind`` selects the geometry; all positions are in the world frame, in metres:

    - ``"plane"``: through ``point_m`` with unit ``normal`` pointing into free space
      (the half-space behind it is solid).
    - ``"sphere"``: ``center_m``, ``radius_m``.
    - ``"box"``: axis-aligned, ``center_m`` and ``half_extents_m``.
    - ``"joint_stop"``: no geometry; joint ``joint`` (name, or index in the world's
      joint order) is blocked beyond ``angle_rad`` on ``side`` ("upper": q may not
      exceed it, "lower": q may not go below it).

    The Cartesian kinds push on the world's collision spheres with
    ``stiffness_n_per_m`` / ``damping_n_s_per_m``; ``joint_stop`` uses
    ``stiffness_n_m_per_rad`` / ``damping_n_m_s_per_rad``. The contact never pulls.
    """

    kind: ObstacleKind
    name: str = ""
    """Free label for logs and the UI."""
    point_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    center_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius_m: float = 0.05
    half_extents_m: tuple[float, float, float] = (0.05, 0.05, 0.05)
    joint: str | int = 0
    angle_rad: float = 0.0
    side: StopSide = "upper"
    stiffness_n_per_m: float = DEFAULT_CONTACT_STIFFNESS_N_PER_M
    damping_n_s_per_m: float = DEFAULT_CONTACT_DAMPING_N_S_PER_M
    stiffness_n_m_per_rad: float = DEFAULT_STOP_STIFFNESS_N_M_PER_RAD
    damping_n_m_s_per_rad: float = DEFAULT_STOP_DAMPING_N_M_S_PER_RAD

    def __post_init__(self) -> None:
        label = f"obstacle {self.name or self.kind!r}"
        if self.kind not in ("plane", "sphere", "box", "joint_stop"):
            raise ConfigError(f"{label}: kind={self.kind!r} is not valid; use 'plane', 'sphere', 'box' or 'joint_stop'")
        if self.side not in ("upper", "lower"):
            raise ConfigError(f"{label}: side={self.side!r} is not valid; use 'upper' or 'lower'")
        for field in ("stiffness_n_per_m", "damping_n_s_per_m", "stiffness_n_m_per_rad", "damping_n_m_s_per_rad"):
            value = getattr(self, field)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ConfigError(f"{label}: {field}={value} must be a finite number >= 0")
        if self.kind == "plane":
            n = _vec3(self.normal, f"{label}: normal")
            if np.linalg.norm(n) < 1e-9:
                raise ConfigError(f"{label}: normal={self.normal!r} must not be zero; e.g. (0, 0, 1) for a floor")
            _vec3(self.point_m, f"{label}: point_m")
        elif self.kind == "sphere":
            _vec3(self.center_m, f"{label}: center_m")
            if not (self.radius_m > 0.0 and math.isfinite(self.radius_m)):
                raise ConfigError(f"{label}: radius_m={self.radius_m} must be > 0")
        elif self.kind == "box":
            _vec3(self.center_m, f"{label}: center_m")
            h = _vec3(self.half_extents_m, f"{label}: half_extents_m")
            if np.any(h <= 0.0):
                raise ConfigError(f"{label}: half_extents_m={self.half_extents_m!r} must all be > 0")
        elif not math.isfinite(self.angle_rad):
            raise ConfigError(f"{label}: angle_rad={self.angle_rad} must be finite")

    @property
    def unit_normal(self) -> np.ndarray:
        """The plane's normal scaled to unit length."""
        n = np.asarray(self.normal, dtype=np.float64)
        return n / np.linalg.norm(n)


class CollisionSphereConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A collision sphere rigidly attached to a frame of the arm."""

    frame: str
    """Pinocchio frame name (a URDF link or joint name)."""
    radius_m: float = 0.02
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Centre of the sphere in the frame's own coordinates."""

    def __post_init__(self) -> None:
        if not (self.radius_m >= 0.0 and math.isfinite(self.radius_m)):
            raise ConfigError(f"collision sphere on {self.frame!r}: radius_m={self.radius_m} must be >= 0")
        _vec3(self.offset_m, f"collision sphere on {self.frame!r}: offset_m")


class UrdfArmConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of :class:`UrdfArmWorld` beyond what the URDF says."""

    friction: FrictionConfig = msgspec.field(default_factory=FrictionConfig)
    armature_kg_m2: float | list[float] = 0.0
    """Reflected motor inertia per joint (rotor inertia times gear ratio squared)."""
    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, -9.81)
    joint_limits: bool = True
    """Render the URDF's position limits as penalty stops."""
    limit_stiffness_n_m_per_rad: float = DEFAULT_STOP_STIFFNESS_N_M_PER_RAD
    limit_damping_n_m_s_per_rad: float = DEFAULT_STOP_DAMPING_N_M_S_PER_RAD
    obstacles: list[ObstacleConfig] = msgspec.field(default_factory=list)
    collision_spheres: list[CollisionSphereConfig] | None = None
    """None: one sphere of ``default_sphere_radius_m`` at every moving link's frame origin."""
    default_sphere_radius_m: float = 0.02
    q0_rad: list[float] | None = None
    """Initial joint positions; None = zeros."""

    def __post_init__(self) -> None:
        g = np.asarray(self.gravity_m_s2, dtype=np.float64)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ConfigError(f"gravity_m_s2={self.gravity_m_s2!r} must be three finite numbers, e.g. (0, 0, -9.81)")
        for field in ("limit_stiffness_n_m_per_rad", "limit_damping_n_m_s_per_rad", "default_sphere_radius_m"):
            value = getattr(self, field)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ConfigError(f"urdf arm: {field}={value} must be a finite number >= 0")


def _paper_friction() -> FrictionConfig:
    return FrictionConfig(viscous_n_m_s_per_rad=1.0e-2)


class SingleLinkConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters of :class:`SingleLinkWorld`; the defaults are the paper's Table I plant."""

    n_links: int = 1
    """Number of identical, independent links (one per servo)."""
    link_inertia_kg_m2: float = 1.0e-3
    """Inertia of the link (and horn) about the shaft."""
    rotor_inertia_kg_m2: float = 0.0
    """Motor rotor inertia reflected to the output shaft (rotor inertia times gear ratio squared)."""
    friction: FrictionConfig = msgspec.field(default_factory=_paper_friction)
    """Viscous 1e-2 N*m*s/rad (the paper's D) and no Coulomb friction by default."""
    link_mass_kg: float = 0.0
    com_distance_m: float = 0.0
    """Distance from the shaft axis to the link's centre of mass."""
    tilt_rad: float = 0.0
    """Tilt of the link's plane of motion from horizontal; 0 = no gravity torque."""
    gravity_m_s2: float = 9.81
    obstacle_rad: float | None = None
    """Angle of the one-sided obstacle; None = no obstacle."""
    obstacle_side: StopSide = "upper"
    obstacle_stiffness_n_m_per_rad: float = DEFAULT_STOP_STIFFNESS_N_M_PER_RAD
    obstacle_damping_n_m_s_per_rad: float = DEFAULT_STOP_DAMPING_N_M_S_PER_RAD
    q0_rad: float = 0.0
    """Initial angle."""

    def __post_init__(self) -> None:
        if self.n_links < 1:
            raise ConfigError(f"n_links={self.n_links} must be >= 1 (one link per servo)")
        for field in (
            "rotor_inertia_kg_m2",
            "link_mass_kg",
            "com_distance_m",
            "gravity_m_s2",
            "obstacle_stiffness_n_m_per_rad",
            "obstacle_damping_n_m_s_per_rad",
        ):
            value = getattr(self, field)
            if not (value >= 0.0 and math.isfinite(value)):
                raise ConfigError(f"single link: {field}={value} must be a finite number >= 0")
        if not (self.link_inertia_kg_m2 + self.rotor_inertia_kg_m2 > 0.0 and math.isfinite(self.link_inertia_kg_m2)):
            raise ConfigError(
                f"single link: link_inertia_kg_m2={self.link_inertia_kg_m2} plus rotor_inertia_kg_m2="
                f"{self.rotor_inertia_kg_m2} must be > 0; the paper uses 1e-3"
            )
        if self.obstacle_side not in ("upper", "lower"):
            raise ConfigError(f"single link: obstacle_side={self.obstacle_side!r} is not valid; use 'upper' or 'lower'")
        for field in ("tilt_rad", "q0_rad"):
            if not math.isfinite(getattr(self, field)):
                raise ConfigError(f"single link: {field}={getattr(self, field)} must be finite")
        if self.obstacle_rad is not None and not math.isfinite(self.obstacle_rad):
            raise ConfigError(f"single link: obstacle_rad={self.obstacle_rad} must be finite or None")
