"""The paper's actuator-module setup: one link on a servo output shaft (the paper's Fig. 5).

Per link (the world can hold ``n_links`` identical, independent ones, one per servo)::

    J ddq = tau_motor + tau_ext + tau_gravity + tau_contact - D dq - Fc * coulomb(dq)
    J = link_inertia + rotor_inertia              (rotor inertia reflected through the gearbox)
    tau_gravity = -m g l sin(tilt) cos(q)         (q = 0: the link points horizontally)

``tilt_rad`` is the angle between the plane the link turns in and the horizontal
plane: 0 (the default, the paper's bench) means the shaft is vertical and
gravity exerts no torque; ``pi / 2`` makes the link a pendulum.

The optional obstacle is one-sided, at ``obstacle_rad``: with side "upper" the
link may not pass above it, with "lower" not below it. It is a penalty
spring-damper (default 500 N*m/rad and 0.5 N*m*s/rad: with the paper's
J = 1e-3 kg*m^2 that is a contact of about 110 Hz with a damping ratio of about
0.35), never pulls, and is integrated linearly implicitly, so even the paper's
K_env = 1e4 N*m/rad is stable at 1 kHz. Friction and integration are those of
:mod:`agents.sim.world`; with friction, gravity and the obstacle off the step is
exactly :class:`agents.sim.plant.LinkPlant`'s.
"""

from __future__ import annotations

import math

import numpy as np

from agents.sim.hand import Hand
from agents.sim.world_config import SingleLinkConfig


class SingleLinkWorld:
    """One link (or ``n_links`` independent ones) on servo shafts; implements :class:`World`."""

    def __init__(self, config: SingleLinkConfig | None = None) -> None:
        self.config = cfg = config if config is not None else SingleLinkConfig()
        n = cfg.n_links
        self.n_joints = n
        self.joint_names = [f"joint{i + 1}" for i in range(n)]
        self.inertia_kg_m2 = np.full(n, cfg.link_inertia_kg_m2 + cfg.rotor_inertia_kg_m2)
        self._inertia_list = self.inertia_kg_m2.tolist()
        self._viscous_list = cfg.friction.viscous(n).tolist()
        self._coulomb_list = cfg.friction.coulomb(n).tolist()
        self._v_s = cfg.friction.stiction_velocity_rad_s
        self._gravity_amplitude_n_m = cfg.link_mass_kg * cfg.gravity_m_s2 * cfg.com_distance_m * math.sin(cfg.tilt_rad)
        self._has_gravity = self._gravity_amplitude_n_m != 0.0
        self._has_obstacle = cfg.obstacle_rad is not None
        self._obstacle_rad = 0.0 if cfg.obstacle_rad is None else float(cfg.obstacle_rad)
        self._side = 1.0 if cfg.obstacle_side == "upper" else -1.0
        self._k = cfg.obstacle_stiffness_n_m_per_rad
        self._c = cfg.obstacle_damping_n_m_s_per_rad
        self.q_rad = np.full(n, cfg.q0_rad)
        self.dq_rad_s = np.zeros(n)
        self.external_torque_n_m = np.zeros(n)
        self.hand = Hand(n)
        """A virtual operator's grip (agents.sim.hand), evaluated in every step."""
        self._contact = np.zeros(n)
        self._ddq_last = np.zeros(n)
        self._core_constants = (
            np.array(self._inertia_list),
            np.array(self._viscous_list),
            np.array(self._coulomb_list),
        )

    def core_arrays(self) -> dict[str, np.ndarray]:
        """The arrays the emulator's compiled physics core steps this world on (agents/sim/physics.py,
        BusPhysics._core_arrays): the state, all updated in place, and the per-link constants."""
        hand = self.hand
        inertia, viscous, coulomb = self._core_constants
        return {
            "world.external_torque_n_m": self.external_torque_n_m,
            "world.inertia_kg_m2": inertia,
            "world.viscous_n_m_s_per_rad": viscous,
            "world.coulomb_n_m": coulomb,
            "world._contact": self._contact,
            "world._ddq_last": self._ddq_last,
            "world.hand.hold_q_rad": hand.hold_q_rad,
            "world.hand.stiffness_n_m_per_rad": hand.stiffness_n_m_per_rad,
            "world.hand.damping_n_m_s_per_rad": hand.damping_n_m_s_per_rad,
            "world.hand.max_torque_n_m": hand.max_torque_n_m,
            "world.hand.spring_torque_n_m": hand.spring_torque_n_m,
        }

    def core_constants(self) -> tuple[float, bool, bool, float, float, float, float, float]:
        """The scalars of :meth:`step` for the compiled core: gravity amplitude, has gravity, has
        an obstacle, its angle, side (+1 upper, -1 lower), stiffness, damping; stiction velocity."""
        return (
            self._gravity_amplitude_n_m,
            self._has_gravity,
            self._has_obstacle,
            self._obstacle_rad,
            self._side,
            self._k,
            self._c,
            self._v_s,
        )

    def reset(self, q_rad: float | np.ndarray | None = None, dq_rad_s: float | np.ndarray = 0.0) -> None:
        """Put the links at ``q_rad`` (default: the config's q0) with velocity ``dq_rad_s``."""
        self.q_rad[:] = self.config.q0_rad if q_rad is None else q_rad
        self.dq_rad_s[:] = dq_rad_s
        self._contact[:] = 0.0
        self._ddq_last[:] = 0.0

    def gravity_torque_n_m(self, q_rad: np.ndarray | None = None) -> np.ndarray:
        """Motor torque that holds each link still at ``q_rad`` (default: now) against gravity.

        Same convention as :meth:`UrdfArmWorld.gravity_torque_n_m` (pinocchio's ``g(q)``):
        the negative of the torque gravity exerts.
        """
        q = self.q_rad if q_rad is None else np.asarray(q_rad, dtype=np.float64)
        return self._gravity_amplitude_n_m * np.cos(q)

    def contact_torque_n_m(self) -> np.ndarray:
        """Torque the obstacle exerted on each link during the last step."""
        return self._contact.copy()

    def step(self, motor_torque_n_m: np.ndarray, dt_s: float, damping_n_m_s_per_rad: np.ndarray | None = None) -> None:
        """Advance by ``dt_s`` (semi-implicit Euler, dissipation and contact implicit).

        A plain float loop over the links: for the handful of links an emulator has it
        is several times cheaper than numpy on tiny arrays.
        """
        q_arr = self.q_rad
        v_arr = self.dq_rad_s
        motor = np.broadcast_to(motor_torque_n_m, q_arr.shape).tolist()
        ext = self.external_torque_n_m
        extra = damping_n_m_s_per_rad  # implicit damping beyond friction: the motors', the hand's
        if self.hand.active:
            ext = ext + self.hand.spring(q_arr)
            hand_d = self.hand.damping_n_m_s_per_rad
            extra = hand_d if extra is None else extra + hand_d
        ext = ext.tolist()
        extra = None if extra is None else np.broadcast_to(extra, q_arr.shape).tolist()
        j_arr = self._inertia_list
        visc = self._viscous_list
        coulomb = self._coulomb_list
        ddq_last = self._ddq_last
        contact = self._contact
        v_s = self._v_s
        for i in range(self.n_joints):
            q = float(q_arr[i])
            v = float(v_arr[i])
            j = j_arr[i]
            tau = motor[i] + ext[i]
            if self._has_gravity:
                tau -= self._gravity_amplitude_n_m * math.cos(q)
            b = visc[i] if extra is None else visc[i] + extra[i]
            if coulomb[i] > 0.0:
                # Coefficient from the predicted end-of-step speed (see agents.sim.world).
                predicted = v + dt_s * float(ddq_last[i])
                speed = abs(predicted) if predicted * v > 0.0 else 0.0
                b += coulomb[i] / max(speed, v_s)
            v_new = (v + dt_s * tau / j) / (1.0 + dt_s * b / j)
            torque = 0.0
            if self._has_obstacle:
                side = self._side
                pen = side * (q - self._obstacle_rad)
                if pen > 0.0:
                    # Linearly implicit spring-damper: -k (pen + dt dq+) - c dq+ in the push direction.
                    spring = -side * self._k * pen
                    coeff = self._k * dt_s + self._c
                    v_contact = (v + dt_s * (tau + spring) / j) / (1.0 + dt_s * (b + coeff) / j)
                    pushing_torque = spring - coeff * v_contact
                    # A penalty contact only pushes: where it would pull, the link is free this step.
                    if side * pushing_torque < 0.0:
                        v_new = v_contact
                        torque = pushing_torque
            contact[i] = torque
            ddq_last[i] = (v_new - v) / dt_s
            v_arr[i] = v_new
            q_arr[i] = q + dt_s * v_new
