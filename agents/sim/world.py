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

from typing import Protocol, runtime_checkable

import numpy as np

from agents.errors import ConfigError
from agents.sim.world_config import ObstacleConfig


@runtime_checkable
class World(Protocol):
    """What the emulator needs from a physics model (docs/emulator.md).

    ``q_rad`` and ``dq_rad_s`` are updated in place by :meth:`step`, so a
    reference taken once stays valid. ``external_torque_n_m`` is the operator's
    (or any environment's) torque per joint; it is added at every step until
    changed.
    """

    n_joints: int
    external_torque_n_m: np.ndarray

    @property
    def q_rad(self) -> np.ndarray:
        """Joint positions, rad (updated in place)."""
        ...

    @property
    def dq_rad_s(self) -> np.ndarray:
        """Joint velocities, rad/s (updated in place)."""
        ...

    def step(self, motor_torque_n_m: np.ndarray, dt_s: float, damping_n_m_s_per_rad: np.ndarray | None = None) -> None:
        """Advance by ``dt_s`` seconds under the given motor torques (one per joint) and the
        motors' speed-linear torque ``-damping * dq``, taken implicitly (on the new speed).
        The emulator passes the same two arrays at every step (BusPhysics reuses them): copy
        them to keep them."""
        ...

    def contact_torque_n_m(self) -> np.ndarray:
        """Torque per joint that the obstacles exerted during the last step."""
        ...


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
