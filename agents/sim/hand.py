"""A virtual operator's hand on an emulated arm: a joint-space impedance evaluated in the physics.

A human hand on a leader arm is an impedance, not a torque source: it holds a pose with some
stiffness and damps what it feels. Sampled over the network (a script publishing torques at
50 Hz from a state that is tens of milliseconds old) the damping of a light joint is an
explicit, delayed controller and goes unstable: it made the emulated ALOHA contact ring at
12 Hz. Here the hand runs inside the world's step, at the edge rate, with the same
integration scheme as friction (see :mod:`agents.sim.world`):

    tau_hand = clip(K * (q_hold - q), -tau_max, +tau_max)      explicit, per step
             - D * dq                                          linearly implicit (added to B)

``K`` and ``D`` are per joint (0 = that joint is not held); the spring part is clipped to
``tau_max`` per joint (a hand does not push a servo into an overload). The constant
``torque_n_m`` of the operator input is added separately by the world, as before.
"""

from __future__ import annotations

import numpy as np

from agents.errors import IgbtError


class Hand:
    """The grip of one virtual operator on ``n_joints`` joints; :meth:`release` lets go."""

    def __init__(self, n_joints: int) -> None:
        self.n_joints = n_joints
        self.hold_q_rad = np.zeros(n_joints)
        self.stiffness_n_m_per_rad = np.zeros(n_joints)
        self.damping_n_m_s_per_rad = np.zeros(n_joints)
        self.max_torque_n_m = np.full(n_joints, np.inf)
        self.active = False
        self.spring_torque_n_m = np.zeros(n_joints)
        """The spring part of the last step (for ground truth)."""

    def grip(self, hold_q_rad, stiffness_n_m_per_rad, damping_n_m_s_per_rad, max_torque_n_m=None) -> None:
        """Hold ``hold_q_rad`` with the given impedance per joint (any may be a scalar)."""
        q = self._per_joint(hold_q_rad, "hold_q_rad", 0.0, signed=True)
        k = self._per_joint(stiffness_n_m_per_rad, "stiffness_n_m_per_rad", 0.0)
        d = self._per_joint(damping_n_m_s_per_rad, "damping_n_m_s_per_rad", 0.0)
        t = self._per_joint(max_torque_n_m, "max_torque_n_m", np.inf, allow_inf=True)
        # In place: the emulator's compiled physics core holds these arrays (agents/sim/physics.py).
        self.hold_q_rad[:], self.stiffness_n_m_per_rad[:], self.damping_n_m_s_per_rad[:] = q, k, d
        self.max_torque_n_m[:] = t
        self.active = bool(np.any(k > 0) or np.any(d > 0))

    def _per_joint(
        self, value, name: str, default: float, *, signed: bool = False, allow_inf: bool = False
    ) -> np.ndarray:
        try:
            a = np.broadcast_to(
                np.asarray(default if value is None else value, dtype=np.float64), (self.n_joints,)
            ).copy()
        except ValueError:
            raise IgbtError(f"hand {name}={value!r}: give one number per joint ({self.n_joints})") from None
        bad = np.isnan(a) | (np.isinf(a) if not allow_inf else np.isneginf(a))
        if bad.any() or (not signed and np.any(a < 0)):
            raise IgbtError(f"hand {name}={value!r} must be finite{'' if signed else ' and >= 0'}")
        return a

    def release(self) -> None:
        self.stiffness_n_m_per_rad[:] = 0.0
        self.damping_n_m_s_per_rad[:] = 0.0
        self.spring_torque_n_m[:] = 0.0
        self.active = False

    def torque_n_m(self, dq_rad_s: np.ndarray) -> np.ndarray:
        """What the hand exerted in the last step (spring and damping), per joint."""
        if not self.active:
            return np.zeros(self.n_joints)
        return self.spring_torque_n_m - self.damping_n_m_s_per_rad * np.asarray(dq_rad_s)

    def spring(self, q_rad: np.ndarray) -> np.ndarray:
        """The explicit (spring) part for this step; also kept in :attr:`spring_torque_n_m`."""
        tau = self.stiffness_n_m_per_rad * (self.hold_q_rad - q_rad)
        np.clip(tau, -self.max_torque_n_m, self.max_torque_n_m, out=tau)
        self.spring_torque_n_m[:] = tau
        return tau
