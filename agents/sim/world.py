"""The physics an emulated bus drives: the :class:`World` protocol and its shared config.

A *world* owns the joint state of whatever the servos are attached to and
advances it under the motor torques the emulator's edge controllers produce.
Two implementations exist:

- :class:`agents.sim.single_link.SingleLinkWorld`: the paper's actuator-module
  setup, one link on a servo output shaft, with an optional one-sided obstacle.
- :class:`agents.sim.urdf_arm.UrdfArmWorld`: an arm from a URDF through
  pinocchio, with gravity, joint-limit stops and Cartesian obstacles.

Both share the friction model and the integration scheme described here, so a
joint behaves the same in either world.

Integration (both worlds): semi-implicit Euler, the velocity first, then the
position with the new velocity. Every *diagonal* joint-space dissipation and
joint-space penalty spring is taken linearly implicit, i.e. as if it acted on
the new velocity: for a term ``-b * dq`` the step solves
``(M + dt * B) dq+ = M dq + dt * (tau - b_explicit)``, and a joint-space spring
``-k * p`` contributes ``dt * k`` to ``B`` as well. That keeps viscous friction,
Coulomb friction and stiff joint stops stable at any step the emulator uses
(1e-4 .. 1e-3 s). Cartesian obstacle contact (through the Jacobian) is explicit;
it is stable while ``dt * sqrt(k / m_eff) < 2`` for the effective mass ``m_eff``
that a collision sphere sees, which the default stiffness satisfies by a wide
margin at ``dt = 5e-4`` for arms of Dynamixel size.

Friction per joint (:class:`FrictionConfig`): viscous ``-D dq`` plus Coulomb
``-Fc dq / max(|dq|, v_s)``, rendered as the damping coefficient
``Fc / max(|dq_pred|, v_s)`` applied implicitly to the new velocity, where
``dq_pred`` is the end-of-step speed predicted from the last acceleration (zero
when the prediction changes sign). Outside the stiction band ``|dq| > v_s`` this
is Coulomb friction of magnitude ``Fc``; inside it is a very stiff damper, so a
joint under a load below ``Fc`` creeps at most at ``v_s * load / Fc`` instead
of chattering. Being a damper it never reverses the velocity, at any step size.
"""

from __future__ import annotations

import math
from typing import Literal, Protocol, runtime_checkable

import msgspec
import numpy as np

from agents.errors import ConfigError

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


@runtime_checkable
class World(Protocol):
    """What the emulator needs from a physics model (docs/emulator.md).

    ``q_rad`` and ``dq_rad_s`` are updated in place by :meth:`step`, so a
    reference taken once stays valid. ``external_torque_n_m`` is the operator's
    (or any environment's) torque per joint; it is added at every step until
    changed.
    """

    n_joints: int
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    external_torque_n_m: np.ndarray

    def step(self, motor_torque_n_m: np.ndarray, dt_s: float, damping_n_m_s_per_rad: np.ndarray | None = None) -> None:
        """Advance by ``dt_s`` seconds under the given motor torques (one per joint) and the
        motors' speed-linear torque ``-damping * dq``, taken implicitly (on the new speed)."""
        ...

    def contact_torque_n_m(self) -> np.ndarray:
        """Torque per joint that the obstacles exerted during the last step."""
        ...


class FrictionConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Joint friction: viscous plus Coulomb with a stiction band (see the module docstring).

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
            raise ConfigError(
                f"{label}: kind={self.kind!r} is not valid; use 'plane', 'sphere', 'box' or 'joint_stop'"
            )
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


def coulomb_damping(
    coulomb_n_m: np.ndarray,
    dq_rad_s: np.ndarray,
    ddq_rad_s2: np.ndarray,
    dt_s: float,
    stiction_velocity_rad_s: float,
) -> np.ndarray:
    """Implicit damping coefficient ``Fc / max(|dq_pred|, v_s)`` that renders Coulomb friction.

    ``dq_pred = dq + dt * ddq`` predicts the end-of-step speed from the last acceleration,
    so that a sliding joint feels ``Fc`` and not more; where the prediction crosses zero
    (the joint is about to stop) the full stiction coefficient ``Fc / v_s`` applies.
    """
    predicted = dq_rad_s + dt_s * ddq_rad_s2
    speed = np.where(predicted * dq_rad_s > 0.0, np.abs(predicted), 0.0)
    return coulomb_n_m / np.maximum(speed, stiction_velocity_rad_s)


class ObstacleGeometry:
    """An :class:`ObstacleConfig` of a Cartesian kind, precomputed for fast sphere queries."""

    def __init__(self, config: ObstacleConfig) -> None:
        if config.kind == "joint_stop":
            raise ConfigError("a joint_stop obstacle has no geometry; it is handled in joint space")
        self.config = config
        self.kind = config.kind
        self.stiffness_n_per_m = config.stiffness_n_per_m
        self.damping_n_s_per_m = config.damping_n_s_per_m
        if config.kind == "plane":
            self._normal = config.unit_normal
            self._offset = float(self._normal @ np.asarray(config.point_m, dtype=np.float64))
            self._normal_rows = np.zeros((0, 3))
        elif config.kind == "sphere":
            self._center = np.asarray(config.center_m, dtype=np.float64)
            self._radius = float(config.radius_m)
        else:
            c = np.asarray(config.center_m, dtype=np.float64)
            h = np.asarray(config.half_extents_m, dtype=np.float64)
            self._lo = c - h
            self._hi = c + h

    def penetration(self, centers_m: np.ndarray, radii_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth (> 0 when touching) and unit push direction for each sphere ``(S, 3)``, ``(S,)``."""
        if self.kind == "plane":
            depth = self._offset + radii_m - centers_m @ self._normal
            if self._normal_rows.shape != centers_m.shape:
                self._normal_rows = np.tile(self._normal, (centers_m.shape[0], 1))
            return depth, self._normal_rows
        if self.kind == "sphere":
            diff = centers_m - self._center
            dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
            depth = self._radius + radii_m - dist
            safe = np.where(dist > 1e-12, dist, 1.0)[:, None]
            normal = np.where(dist[:, None] > 1e-12, diff / safe, np.array([0.0, 0.0, 1.0]))
            return depth, normal
        closest = np.clip(centers_m, self._lo, self._hi)
        diff = centers_m - closest
        dist = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        depth = radii_m - dist
        normal = diff / np.where(dist > 1e-12, dist, 1.0)[:, None]
        inside = dist <= 1e-12
        if inside.any():
            # Centre inside the box: push out through the nearest face.
            to_hi = self._hi - centers_m[inside]
            to_lo = centers_m[inside] - self._lo
            gaps = np.concatenate([to_hi, to_lo], axis=1)
            face = np.argmin(gaps, axis=1)
            depth[inside] = radii_m[inside] + gaps[np.arange(face.size), face]
            n_in = np.zeros((face.size, 3))
            n_in[np.arange(face.size), face % 3] = np.where(face < 3, 1.0, -1.0)
            normal[inside] = n_in
        return depth, normal
