"""An arm from a URDF, simulated with pinocchio: the physics behind an emulated bus.

Joint space is the URDF's actuated joints in pinocchio order (``joint_names``);
every joint must have one position and one velocity coordinate (revolute or
prismatic: give a "continuous" joint limits and make it revolute).

Per step (semi-implicit Euler, see :mod:`agents.sim.world`)::

    (M(q) + A + dt B) ddq = tau - h(q, dq) - B dq       dq += dt ddq;  q += dt dq
    tau = tau_motor + tau_ext + J_op^T F_op + J_c^T F_c + tau_stops(spring part)

``M`` from the URDF, ``A = model.armature`` the reflected motor inertia, ``h``
gravity plus Coriolis (``pin.aba`` evaluates it all), ``B`` the diagonal of
implicit dissipation: viscous friction, the Coulomb coefficient, and for every
joint stop in contact (URDF limits and ``joint_stop`` obstacles) ``dt k + c``.
``F_c`` are the penalty forces of Cartesian obstacles on collision spheres
attached to frames, ``J_c`` the point Jacobians of the sphere centres
(LOCAL_WORLD_ALIGNED). ``F_op`` are operator forces at named frames. Contacts
are frictionless and never pull.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pinocchio as pin

from agents.errors import ConfigError, IgbtError
from agents.sim.hand import Hand
from agents.sim.world import ObstacleGeometry
from agents.sim.world_config import CollisionSphereConfig, UrdfArmConfig, per_joint

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_FAR_RAD = 1.0e30
"""Angle of a stop that does not exist (finite, so that 0 * distance stays 0)."""


def load_model(urdf: str | os.PathLike[str]) -> pin.Model:
    """Build a pinocchio model from a URDF path or a URDF XML string (fixed base)."""
    text: str
    if isinstance(urdf, str) and urdf.lstrip().startswith("<"):
        text, where = urdf, "the URDF string"
    else:
        path = Path(urdf)
        if not path.is_file():
            raise ConfigError(f"URDF file {str(path)!r} does not exist; pass the path of a .urdf file or its XML text")
        text, where = path.read_text(), repr(str(path))
    try:
        model = pin.buildModelFromXML(text)
    except (RuntimeError, ValueError) as exc:
        raise ConfigError(
            f"could not parse {where} as URDF ({exc}); check it with `check_urdf` from liburdfdom-tools"
        ) from exc
    if model.nv == 0:
        raise ConfigError(f"{where} has no movable joint; a World needs at least one revolute joint")
    for jid in range(1, model.njoints):
        joint = model.joints[jid]
        if joint.nq != 1 or joint.nv != 1:
            raise ConfigError(
                f"joint {model.names[jid]!r} in {where} is a {joint.shortname()} with {joint.nq} position "
                "coordinates; only revolute and prismatic joints are supported (make a continuous joint "
                "revolute with limits)"
            )
    return model


class UrdfArmWorld:
    """Pinocchio forward dynamics of a fixed-base arm; implements :class:`World`.

    :meth:`step` owns its own pinocchio Data; the query helpers (``gravity_torque_n_m``,
    ``frame_position``, ``frame_jacobian``, ``mechanical_energy_j``) share a second one, so
    call those from one thread at a time. To teleport the arm use :meth:`reset` (writing
    ``q_rad`` in place also works: contact checks follow the actual positions).
    """

    def __init__(self, urdf: str | os.PathLike[str], config: UrdfArmConfig | None = None) -> None:
        self.config = cfg = config if config is not None else UrdfArmConfig()
        self.model = model = load_model(urdf)
        n = model.nv
        self.n_joints = n
        self.joint_names: list[str] = [model.names[j] for j in range(1, model.njoints)]
        model.gravity.linear = np.asarray(cfg.gravity_m_s2, dtype=np.float64)
        self.armature_kg_m2 = per_joint(cfg.armature_kg_m2, n, "armature_kg_m2")
        model.armature[:] = self.armature_kg_m2
        # The step uses a copy whose armature also carries dt * B (the implicit terms).
        self._dyn_model = pin.Model(model)
        self._armature_dt_s = math.nan
        self._data = self._dyn_model.createData()
        self._aux = model.createData()
        self._viscous = cfg.friction.viscous(n)
        self._coulomb = cfg.friction.coulomb(n)
        self._has_coulomb = bool(np.any(self._coulomb > 0.0))
        self._v_s = cfg.friction.stiction_velocity_rad_s
        self.lower_limit_rad = np.asarray(model.lowerPositionLimit, dtype=np.float64).copy()
        self.upper_limit_rad = np.asarray(model.upperPositionLimit, dtype=np.float64).copy()
        self._build_stops(cfg)
        self._build_contacts(cfg)
        self._op_forces: dict[int, np.ndarray] = {}
        self.q_rad = np.zeros(n)
        self.dq_rad_s = np.zeros(n)
        self.external_torque_n_m = np.zeros(n)
        self.hand = Hand(n)
        """A virtual operator's grip (agents.sim.hand), evaluated in every step."""
        self._ddq_last = np.zeros(n)
        if cfg.q0_rad is not None:
            self.reset(np.asarray(cfg.q0_rad, dtype=np.float64))
        self._contact_torque = np.zeros(n)
        self._limit_torque = np.zeros(n)
        # Scratch of step(), allocated once (numpy's per-call cost on 6-element arrays is most of a
        # step; allocating each temporary adds to it). Every one is written before it is read.
        self._tau = np.zeros(n)
        self._b = np.zeros(n)
        self._tmp = np.zeros(n)
        self._tmp2 = np.zeros(n)
        self._armature = self._dyn_model.armature
        """pinocchio's armature vector of the dynamics copy, a view (its memory, not a copy)."""
        self._pushes: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        """Per obstacle in contact in the last step: sphere rows, force magnitudes, push directions."""

    # -- construction -------------------------------------------------------------------
    def joint_index(self, joint: str | int) -> int:
        """Index of a joint given by name or index; IgbtError listing the joints otherwise."""
        if isinstance(joint, int) and 0 <= joint < self.n_joints:
            return joint
        if isinstance(joint, str) and joint in self.joint_names:
            return self.joint_names.index(joint)
        raise ConfigError(
            f"joint {joint!r} is not in this arm; valid joints: {self.joint_names} (or 0..{self.n_joints - 1})"
        )

    def frame_id(self, frame_name: str) -> int:
        """Pinocchio frame id of ``frame_name``; IgbtError listing the frames otherwise."""
        if not self.model.existFrame(frame_name):
            names = [f.name for f in self.model.frames]
            raise IgbtError(f"frame {frame_name!r} is not in the URDF; valid frames: {names}")
        return self.model.getFrameId(frame_name)

    def _build_stops(self, cfg: UrdfArmConfig) -> None:
        """One upper and one lower stop per joint: the tighter of the URDF limit and any joint_stop.

        Per side, ``angle`` is ``+-_FAR_RAD`` when there is no stop; ``is_obstacle`` says whether
        the torque counts as contact (a joint_stop obstacle) or as a limit.
        """
        n = self.n_joints
        hi = np.full(n, _FAR_RAD)
        lo = np.full(n, -_FAR_RAD)
        k = np.zeros((2, n))
        c = np.zeros((2, n))
        obstacle = np.zeros((2, n), dtype=bool)
        if cfg.joint_limits:
            ok = np.isfinite(self.lower_limit_rad) & np.isfinite(self.upper_limit_rad)
            ok &= self.lower_limit_rad < self.upper_limit_rad
            hi = np.where(ok, self.upper_limit_rad, hi)
            lo = np.where(ok, self.lower_limit_rad, lo)
            k[:, ok] = cfg.limit_stiffness_n_m_per_rad
            c[:, ok] = cfg.limit_damping_n_m_s_per_rad
        for obs in cfg.obstacles:
            if obs.kind != "joint_stop":
                continue
            j = self.joint_index(obs.joint)
            row = 0 if obs.side == "upper" else 1
            if (row == 0 and obs.angle_rad < hi[j]) or (row == 1 and obs.angle_rad > lo[j]):
                (hi if row == 0 else lo)[j] = obs.angle_rad
                k[row, j] = obs.stiffness_n_m_per_rad
                c[row, j] = obs.damping_n_m_s_per_rad
                obstacle[row, j] = True
        self._stop_hi = hi
        self._stop_lo = lo
        self._stop_hi_list: list[float] = hi.tolist()
        self._stop_lo_list: list[float] = lo.tolist()
        self._stop_k = k.tolist()
        self._stop_c = c.tolist()
        self._stop_obstacle = obstacle.tolist()
        self._has_stops = bool(np.any(hi < _FAR_RAD) or np.any(lo > -_FAR_RAD))

    def _build_contacts(self, cfg: UrdfArmConfig) -> None:
        model = self.model
        if cfg.collision_spheres is None:
            spheres = [
                CollisionSphereConfig(frame=f.name, radius_m=cfg.default_sphere_radius_m)
                for f in model.frames
                if f.type == pin.FrameType.BODY and f.parentJoint > 0
            ]
        else:
            spheres = list(cfg.collision_spheres)
        self.collision_frames: list[str] = [s.frame for s in spheres]
        self._sphere_fids = [self.frame_id(s.frame) for s in spheres]
        self._sphere_radius = np.array([s.radius_m for s in spheres], dtype=np.float64)
        self._sphere_offset = np.array([s.offset_m for s in spheres], dtype=np.float64).reshape(-1, 3)
        self._sphere_has_offset = [bool(np.any(o != 0.0)) for o in self._sphere_offset]
        self._centers = np.zeros((len(spheres), 3))
        self._geometries = [ObstacleGeometry(o) for o in cfg.obstacles if o.kind != "joint_stop"]
        self._has_cartesian = bool(self._geometries) and bool(spheres)
        self._jac_buffer = np.empty((len(spheres), 3, self.n_joints))
        # No sphere centre moves farther than lever * sum(|q - q_check|) from where it was at the
        # last contact check: the lever bounds every distance from a joint axis to a sphere (the
        # sum of all joint offsets plus the farthest sphere; >= 1 m/m for prismatic joints).
        # While that is below the gap found at the check, no contact can have started.
        chain_m = sum(float(np.linalg.norm(model.jointPlacements[j].translation)) for j in range(1, model.njoints))
        reach_m = max(
            (
                float(np.linalg.norm(model.frames[fid].placement.translation)) + float(np.linalg.norm(off))
                for fid, off in zip(self._sphere_fids, self._sphere_offset)
            ),
            default=0.0,
        )
        self._lever_m = max(chain_m + reach_m, 1.0)
        self._gap_check_m = 0.0
        self._q_check = np.zeros(self.n_joints)

    # -- state and queries --------------------------------------------------------------
    def reset(self, q_rad: np.ndarray | None = None, dq_rad_s: np.ndarray | float = 0.0) -> None:
        """Put the arm at ``q_rad`` (default: the config's q0 or zeros) with velocity ``dq_rad_s``."""
        if q_rad is None:
            q_rad = np.zeros(self.n_joints) if self.config.q0_rad is None else np.asarray(self.config.q0_rad)
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != (self.n_joints,):
            raise ConfigError(f"q_rad has shape {q.shape}; the arm has {self.n_joints} joints {self.joint_names}")
        self.q_rad[:] = q
        self.dq_rad_s[:] = dq_rad_s
        self._ddq_last[:] = 0.0
        self._gap_check_m = 0.0

    def set_operator_force(self, frame_name: str, force_xyz_n: np.ndarray | tuple[float, float, float]) -> None:
        """Apply a world-frame force at the origin of ``frame_name`` from now on (zero removes it)."""
        fid = self.frame_id(frame_name)
        force = np.asarray(force_xyz_n, dtype=np.float64)
        if force.shape != (3,) or not np.all(np.isfinite(force)):
            raise IgbtError(f"force_xyz_n={force_xyz_n!r} must be three finite numbers in newtons")
        if np.any(force != 0.0):
            self._op_forces[fid] = force.copy()
        else:
            self._op_forces.pop(fid, None)

    def clear_operator_forces(self) -> None:
        """Remove every operator force."""
        self._op_forces.clear()

    def gravity_torque_n_m(self, q_rad: np.ndarray | None = None) -> np.ndarray:
        """Generalised gravity torque at ``q_rad`` (default: now): the torque that holds the arm."""
        q = self.q_rad if q_rad is None else np.asarray(q_rad, dtype=np.float64)
        return pin.computeGeneralizedGravity(self.model, self._aux, q).reshape(-1).copy()

    def frame_position(self, frame_name: str, q_rad: np.ndarray | None = None) -> np.ndarray:
        """World position of a frame's origin at ``q_rad`` (default: now), metres."""
        fid = self.frame_id(frame_name)
        q = self.q_rad if q_rad is None else np.asarray(q_rad, dtype=np.float64)
        pin.framesForwardKinematics(self.model, self._aux, q)
        return self._aux.oMf[fid].translation.copy()

    def frame_jacobian(self, frame_name: str, q_rad: np.ndarray | None = None) -> np.ndarray:
        """6 x n Jacobian of a frame's origin in LOCAL_WORLD_ALIGNED (linear rows first)."""
        fid = self.frame_id(frame_name)
        q = self.q_rad if q_rad is None else np.asarray(q_rad, dtype=np.float64)
        return pin.computeFrameJacobian(self.model, self._aux, q, fid, _LWA).reshape(6, -1).copy()

    def mechanical_energy_j(self) -> float:
        """Kinetic (with armature) plus gravitational potential energy now."""
        q, v = self.q_rad, self.dq_rad_s
        mass = pin.crba(self.model, self._aux, q)
        mass = np.triu(mass) + np.triu(mass, 1).T
        kinetic = 0.5 * float(v @ mass @ v)
        potential = float(pin.computePotentialEnergy(self.model, self._aux, q))
        return kinetic + potential

    def contact_torque_n_m(self) -> np.ndarray:
        """Joint torque the obstacles (Cartesian and joint_stop) exerted during the last step."""
        return self._contact_torque.copy()

    def contact_force_n(self) -> np.ndarray:
        """World-frame force on each collision sphere (rows as ``collision_frames``) in the last step."""
        force = np.zeros((len(self.collision_frames), 3))
        for touching, magnitude, normal in self._pushes:
            force[touching] += magnitude[:, None] * normal
        return force

    def limit_torque_n_m(self) -> np.ndarray:
        """Joint torque the URDF limit stops exerted during the last step."""
        return self._limit_torque.copy()

    # -- dynamics -----------------------------------------------------------------------
    def _cartesian_contacts(self, tau: np.ndarray) -> None:
        """Add the obstacles' penalty forces on the collision spheres to ``tau`` (explicit)."""
        data = self._data
        model = self._dyn_model
        centers = self._centers
        oMf = data.oMf
        fids = self._sphere_fids
        for i, fid in enumerate(fids):
            placement = oMf[fid]
            if self._sphere_has_offset[i]:
                centers[i] = placement.translation + placement.rotation @ self._sphere_offset[i]
            else:
                centers[i] = placement.translation
        self._pushes.clear()
        radius = self._sphere_radius
        v = self.dq_rad_s
        nearest_gap = math.inf
        for geom in self._geometries:
            depth, normal = geom.penetration(centers, radius)
            touching = (depth > 0.0).nonzero()[0]
            if touching.size == 0:
                nearest_gap = min(nearest_gap, float(-depth.max()))
                continue
            nearest_gap = 0.0
            jac = self._jac_buffer[: touching.size]
            for t, i in enumerate(touching.tolist()):
                full = pin.getFrameJacobian(model, data, fids[i], _LWA).reshape(6, -1)
                if self._sphere_has_offset[i]:
                    r = centers[i] - oMf[fids[i]].translation
                    jac[t] = full[:3] - np.cross(r, full[3:].T).T
                else:
                    jac[t] = full[:3]
            n = normal[touching]
            # Row t of g is J_t^T n_t: the joint torque per newton along the push direction.
            g = np.matmul(n[:, None, :], jac)[:, 0, :]
            normal_speed = g @ v
            magnitude = np.maximum(
                geom.stiffness_n_per_m * depth[touching] - geom.damping_n_s_per_m * normal_speed, 0.0
            )
            self._pushes.append((touching, magnitude, n))
            tau_c = magnitude @ g
            self._contact_torque += tau_c
            tau += tau_c
        # Until the spheres may have moved by this much, no contact can start (see _build_contacts).
        self._gap_check_m = nearest_gap
        self._q_check[:] = self.q_rad

    def _moved_since_check(self) -> float:
        """``sum(|q - q_check|)``, rad: how far the joints moved since the last contact check."""
        moved = np.subtract(self.q_rad, self._q_check, out=self._tmp2)
        return float(np.add.reduce(np.abs(moved, out=moved)))

    def _stops(self, tau: np.ndarray, b: np.ndarray, dt_s: float) -> list[tuple[int, float, float, bool]]:
        """Add the spring part of every engaged stop to ``tau`` and its implicit part to ``b``."""
        v = self.dq_rad_s
        hi, lo = self._stop_hi_list, self._stop_lo_list
        engaged = []
        for j, qj in enumerate(self.q_rad.tolist()):  # floats: cheaper than numpy for a few joints
            if qj > hi[j]:
                row, side, pen = 0, 1.0, qj - hi[j]
            elif qj < lo[j]:
                row, side, pen = 1, -1.0, lo[j] - qj
            else:
                continue
            k = self._stop_k[row][j]
            c = self._stop_c[row][j]
            if k * pen + c * side * float(v[j]) < 0.0:
                continue  # leaving faster than the spring pushes: a penalty contact never pulls
            spring = -side * k * pen
            coeff = k * dt_s + c
            tau[j] += spring
            b[j] += coeff
            engaged.append((j, spring, coeff, self._stop_obstacle[row][j]))
        return engaged

    def _accelerate(self, tau: np.ndarray, b: np.ndarray, dt_s: float) -> np.ndarray:
        """Solve ``(M + A + dt B) ddq = tau - h - B dq`` with one ABA call."""
        tmp = self._tmp
        if b is not self._viscous or dt_s != self._armature_dt_s:
            # The implicit terms ride on the armature of the dynamics copy (see the module docstring).
            np.multiply(dt_s, b, out=tmp)
            np.add(self.armature_kg_m2, tmp, out=self._armature)
            self._armature_dt_s = dt_s if b is self._viscous else math.nan
        np.multiply(b, self.dq_rad_s, out=tmp)
        return pin.aba(self._dyn_model, self._data, self.q_rad, self.dq_rad_s, np.subtract(tau, tmp, out=tmp))

    def _coulomb_damping(self, dt_s: float) -> np.ndarray:
        """:func:`agents.sim.world.coulomb_damping` for this step, in the scratch arrays."""
        v = self.dq_rad_s
        predicted = np.multiply(dt_s, self._ddq_last, out=self._tmp)
        np.add(v, predicted, out=predicted)
        sliding = np.multiply(predicted, v, out=self._tmp2) > 0.0
        speed = np.abs(predicted, out=predicted)
        speed *= sliding  # 0 where the predicted speed changes sign (the stiction coefficient)
        np.maximum(speed, self._v_s, out=speed)
        return np.divide(self._coulomb, speed, out=speed)

    def step(self, motor_torque_n_m: np.ndarray, dt_s: float, damping_n_m_s_per_rad: np.ndarray | None = None) -> None:
        """Advance by ``dt_s`` seconds under the motor torques (one per joint, N*m); the
        optional extra damping per joint (the motors' speed-linear part) is implicit."""
        q = self.q_rad
        v = self.dq_rad_s
        tau = np.add(motor_torque_n_m, self.external_torque_n_m, out=self._tau)
        b = self._viscous
        if damping_n_m_s_per_rad is not None:
            b = np.add(b, damping_n_m_s_per_rad, out=self._b)
        if self.hand.active:
            tau += self.hand.spring(q)
            b = np.add(b, self.hand.damping_n_m_s_per_rad, out=self._b)
        if self._has_coulomb:
            # Coefficient from the predicted end-of-step speed, so that it renders Fc while sliding.
            b = np.add(b, self._coulomb_damping(dt_s), out=self._b)
        engaged = None
        if self._has_stops and (np.count_nonzero(q > self._stop_hi) or np.count_nonzero(q < self._stop_lo)):
            if b is self._viscous:  # the stops add to b
                b = self._b
                b[:] = self._viscous
            engaged = self._stops(tau, b, dt_s)
        self._contact_torque[:] = 0.0
        cartesian = self._has_cartesian and (
            self._gap_check_m <= 0.0 or self._lever_m * self._moved_since_check() >= self._gap_check_m
        )
        if self._has_cartesian and not cartesian:
            self._pushes.clear()
        if cartesian or self._op_forces:
            pin.computeJointJacobians(self._dyn_model, self._data, q)
            if cartesian:
                pin.updateFramePlacements(self._dyn_model, self._data)
                self._cartesian_contacts(tau)
            for fid, force in self._op_forces.items():
                jac = pin.getFrameJacobian(self._dyn_model, self._data, fid, _LWA).reshape(6, -1)
                tau += jac[:3].T @ force
        ddq = self._accelerate(tau, b, dt_s)
        if engaged:
            # A penalty stop only pushes: drop the stops that would pull in this step and solve again.
            v_next = v + dt_s * ddq
            pulling = [e for e in engaged if e[1] * (e[1] - e[2] * float(v_next[e[0]])) < 0.0]
            if pulling:
                for j, spring, coeff, _ in pulling:
                    tau[j] -= spring
                    b[j] -= coeff
                engaged = [e for e in engaged if e not in pulling]
                ddq = self._accelerate(tau, b, dt_s)
        v += np.multiply(dt_s, ddq, out=self._tmp2)
        q += np.multiply(dt_s, v, out=self._tmp2)
        self._ddq_last[:] = ddq
        self._limit_torque[:] = 0.0
        if engaged:
            for j, spring, coeff, is_obstacle in engaged:
                torque = spring - coeff * float(v[j])
                if is_obstacle:
                    self._contact_torque[j] += torque
                else:
                    self._limit_torque[j] = torque
