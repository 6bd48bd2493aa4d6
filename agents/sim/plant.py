"""The paper's plant ``P = 1 / (J s^2 + D s)``, vectorised over independent joints.

Each joint is a rigid link of inertia ``J`` with viscous damping ``D`` driven by
the motor torque plus an external torque (the operator's hand, an obstacle).
Integration is semi-implicit Euler with the damping term implicit, which stays
stable for any ``D * dt / J`` and for the stiff contacts of the paper
(``K_env = 1e4`` at ``dt = 1e-4``).
"""

from __future__ import annotations

import numpy as np


class LinkPlant:
    """Independent single-DoF links ``J ddq + D dq = tau_motor + tau_ext``."""

    def __init__(
        self,
        n_joints: int,
        inertia_kg_m2: float | np.ndarray,
        damping_n_m_s_per_rad: float | np.ndarray,
        q0_rad: float | np.ndarray = 0.0,
    ) -> None:
        self.inertia = np.broadcast_to(np.asarray(inertia_kg_m2, dtype=np.float64), (n_joints,)).copy()
        self.damping = np.broadcast_to(np.asarray(damping_n_m_s_per_rad, dtype=np.float64), (n_joints,)).copy()
        if np.any(self.inertia <= 0):
            raise ValueError(f"inertia_kg_m2 must be > 0, got {self.inertia}")
        if np.any(self.damping < 0):
            raise ValueError(f"damping_n_m_s_per_rad must be >= 0, got {self.damping}")
        self.q_rad = np.broadcast_to(np.asarray(q0_rad, dtype=np.float64), (n_joints,)).copy()
        self.dq_rad_s = np.zeros(n_joints)

    def step(self, torque_n_m: np.ndarray, dt_s: float, damping_n_m_s_per_rad: np.ndarray | None = None) -> None:
        """Advance by ``dt_s`` under the total applied torque (motor plus external); the optional
        extra damping (a motor's back-EMF, ...) is implicit like ``D``."""
        j = self.inertia
        d = self.damping if damping_n_m_s_per_rad is None else self.damping + damping_n_m_s_per_rad
        # In place (the World protocol; the emulator's compiled physics core holds these arrays).
        self.dq_rad_s[:] = (self.dq_rad_s + dt_s * torque_n_m / j) / (1.0 + dt_s * d / j)
        self.q_rad += dt_s * self.dq_rad_s
