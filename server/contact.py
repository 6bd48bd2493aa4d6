"""The follower's contact force at its end effector, estimated from its motor currents.

A follower joint's current beyond the gravity feedforward is the torque it spends against
whatever holds it back::

    tau_push = kt * (i_f - i_ff)                 per joint, N*m (kt from agents/dynamixel/table.py)

In a static contact at the end effector the environment pushes the arm with a force ``F`` and
``J_v^T F = -tau_push``, ``J_v`` the 3 x n linear rows of the end-effector frame's Jacobian
(pinocchio, LOCAL_WORLD_ALIGNED: world axes, i.e. the arm's base frame). The estimate is the
damped least-squares solution::

    F = -(J_v J_v^T + lambda^2 I)^-1 J_v tau_push

For an arm of three or more joints that move the end effector (openmanipulator_x, koch, aloha)
it is the 3D force that best explains the torques. For an arm of one or two such joints (the
xm430 link) ``J_v J_v^T`` has rank 1 or 2: the estimate is the smallest force that explains the
torques, the force along the directions the arm can sense (its motion directions); a push along
the link, or across its plane, is invisible to the motors and reads zero. ``lambda`` (m) keeps a
singular pose (stretched out, joints aligned) from blowing up: along a direction the arm moves
less than ``lambda`` per radian the estimate is attenuated instead of amplified (at most
``|tau| / (2 lambda)``).

Friction and the arm's own acceleration also show up in the current, so the estimate is that of
a slow contact; docs/contact.md gives the error measured on the emulator.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin

from agents.errors import ConfigError
from server.gravity import load_urdf_dynamics

DAMPING_M = 0.01
"""``lambda`` of the damped least squares, metres of end-effector motion per radian."""

EE_FRAME = "ee_link"
"""The end-effector frame of the shipped URDFs (the last body of the chain when absent)."""

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def force_from_torque(jac_linear: np.ndarray, tau_push_n_m: np.ndarray, damping_m: float = DAMPING_M) -> np.ndarray:
    """The force (N, 3) the environment exerts at a point whose 3 x n Jacobian is ``jac_linear``,
    from the torques ``tau_push`` the joints spend against it (damped least squares)."""
    j = np.asarray(jac_linear, dtype=float)
    tau = np.asarray(tau_push_n_m, dtype=float)
    a = j @ j.T + (damping_m**2) * np.eye(3)
    return -np.linalg.solve(a, j @ tau)


class ContactEstimator:
    """The end-effector force of one arm from its joints and currents (the URDF through pinocchio).

    ``joint_names`` and ``motor_models``: the arm's bus joints in bus order (a URDF joint the bus
    does not drive stays at 0, as in server/gravity.py).
    """

    def __init__(
        self,
        urdf_path: str,
        joint_names: Sequence[str],
        motor_models: Sequence[str],
        ee_frame: str | None = None,
        damping_m: float = DAMPING_M,
    ) -> None:
        arm = load_urdf_dynamics(urdf_path, joint_names, motor_models, "the contact estimate")
        self.model, self.data, self.idx_q, self.idx_v, self.kt = arm
        self.frame = self._pick_frame(ee_frame)
        self.frame_name = self.model.frames[self.frame].name
        self.damping_m = damping_m
        self._q = pin.neutral(self.model)

    def _pick_frame(self, ee_frame: str | None) -> int:
        name = ee_frame or EE_FRAME
        if self.model.existFrame(name):
            return int(self.model.getFrameId(name))
        if ee_frame is not None:
            frames = [f.name for f in self.model.frames]
            raise ConfigError(f"frame {ee_frame!r} is not in the URDF; valid frames: {frames}")
        bodies = [k for k, f in enumerate(self.model.frames) if f.type == pin.FrameType.BODY]
        return max(bodies, key=lambda k: (self._depth(self.model.frames[k].parentJoint), k))

    def _depth(self, joint: int) -> int:
        depth = 0
        while joint > 0:
            joint = self.model.parents[joint]
            depth += 1
        return depth

    def _set_q(self, q_rad: Any) -> np.ndarray:
        self._q[self.idx_q] = np.asarray(q_rad, dtype=float)
        return self._q

    def jacobian(self, q_rad: Any) -> np.ndarray:
        """3 x n linear Jacobian of the end effector at ``q_rad`` (bus order columns), m/rad."""
        full = pin.computeFrameJacobian(self.model, self.data, self._set_q(q_rad), self.frame, _LWA)
        return np.asarray(full).reshape(6, -1)[:3, self.idx_v]

    def position_m(self, q_rad: Any) -> np.ndarray:
        """The end effector's position in the arm's base frame, m."""
        pin.framesForwardKinematics(self.model, self.data, self._set_q(q_rad))
        return np.asarray(self.data.oMf[self.frame].translation, dtype=float).copy()

    def push_torque_n_m(self, current_a: Any, feedforward_a: Any) -> np.ndarray:
        """``kt (i_f - i_ff)`` per joint."""
        return self.kt * (np.asarray(current_a, dtype=float) - np.asarray(feedforward_a, dtype=float))

    def estimate_force(self, q_rad: Any, current_a: Any, feedforward_a: Any) -> np.ndarray:
        """The force (N, base frame) the environment exerts on the end effector."""
        return force_from_torque(self.jacobian(q_rad), self.push_torque_n_m(current_a, feedforward_a), self.damping_m)


def estimate_force(
    model: ContactEstimator, q_rad: np.ndarray, current_a: np.ndarray, feedforward_a: np.ndarray
) -> np.ndarray:
    """:meth:`ContactEstimator.estimate_force` as a function."""
    return model.estimate_force(q_rad, current_a, feedforward_a)
