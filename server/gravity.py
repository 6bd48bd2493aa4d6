"""Gravity feedforward ``i_ff``: the follower's holding torque from its URDF, as motor current.

``tau_g(q) = pin.computeGeneralizedGravity`` at the follower's measured joints
(joints of the URDF that the bus does not drive, e.g. a gripper, stay at 0),
turned into current through each motor's torque constant from the motor table.
A model that raises, returns non-finite values or more than ``max_current_a``
is treated as faulty: the feedforward falls back to zero and says why, so the
mode keeps the arms safe (IGBT then gates on the raw follower current).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from agents.dynamixel.table import get_model
from agents.errors import ConfigError


class UrdfDynamics(NamedTuple):
    """An arm's URDF in pinocchio, with its bus joints' indices and torque constants (bus order)."""

    model: pin.Model
    data: pin.Data
    idx_q: np.ndarray
    idx_v: np.ndarray
    kt: np.ndarray


def load_urdf_dynamics(
    urdf_path: str, joint_names: Sequence[str], motor_models: Sequence[str], purpose: str
) -> UrdfDynamics:
    """Load ``urdf_path`` for ``purpose`` (said in the error); every config joint must be in it."""
    try:
        model = pin.buildModelFromUrdf(urdf_path)
    except (RuntimeError, ValueError, OSError) as exc:
        raise ConfigError(f"could not load the URDF {urdf_path} for {purpose}: {exc}") from None
    names = [model.names[j] for j in range(1, model.njoints)]
    missing = [n for n in joint_names if n not in names]
    if missing:
        raise ConfigError(f"{urdf_path}: joints {missing} of the config are not in the URDF; its joints are {names}")
    ids = [model.getJointId(n) for n in joint_names]
    return UrdfDynamics(
        model,
        model.createData(),
        np.array([model.joints[i].idx_q for i in ids], dtype=int),
        np.array([model.joints[i].idx_v for i in ids], dtype=int),
        np.array([get_model(m).torque_constant_n_m_per_a for m in motor_models], dtype=float),
    )


class GravityModel:
    def __init__(
        self, urdf_path: str, joint_names: Sequence[str], motor_models: Sequence[str], max_current_a: float = 2.0
    ) -> None:
        arm = load_urdf_dynamics(urdf_path, joint_names, motor_models, "gravity feedforward")
        self.model, self.data, self.idx_q, self.idx_v, self.kt = arm
        self.max_current_a = max_current_a
        self._q = pin.neutral(self.model)
        n = len(self.idx_q)
        contiguous = lambda idx: bool(n) and np.array_equal(idx, np.arange(idx[0], idx[0] + n))  # noqa: E731
        # The joints' entries as slices where they are one run (the usual URDF): cheaper than fancy indexing.
        self._sel_q = slice(int(self.idx_q[0]), int(self.idx_q[0]) + n) if contiguous(self.idx_q) else self.idx_q
        self._sel_v = slice(int(self.idx_v[0]), int(self.idx_v[0]) + n) if contiguous(self.idx_v) else self.idx_v
        self.faults = 0
        self.last_fault = ""

    def torque_n_m(self, q_rad: np.ndarray) -> np.ndarray:
        self._q[self._sel_q] = q_rad
        return pin.computeGeneralizedGravity(self.model, self.data, self._q)[self._sel_v]

    def current_a(self, q_rad: np.ndarray) -> np.ndarray:
        """Feedforward current per joint; zeros (and a counted fault) when the model misbehaves."""
        try:
            i = self.torque_n_m(np.asarray(q_rad, dtype=float)) / self.kt
        except Exception as exc:  # noqa: BLE001 - any model failure must fall back safely
            return self._fallback(f"gravity model raised {type(exc).__name__}: {exc}")
        values = i.tolist()  # a few joints: checked in Python, faster than numpy's reductions
        if not all(map(math.isfinite, values)):
            return self._fallback("gravity model returned a non-finite value")
        worst = max(map(abs, values), default=0.0)
        if worst > self.max_current_a:
            return self._fallback(
                f"gravity feedforward {worst:.2f} A exceeds {self.max_current_a:g} A "
                "(check the URDF masses and the joint offsets)"
            )
        return i

    def _fallback(self, reason: str) -> np.ndarray:
        self.faults += 1
        self.last_fault = reason
        return np.zeros(len(self.idx_v))


def default_alpha(
    leader_models: Sequence[str],
    follower_models: Sequence[str],
    leader_servos: Sequence[int] | None = None,
    follower_servos: Sequence[int] | None = None,
) -> list[float]:
    """Per joint, the force scale between unlike actuators as a current ratio.

    The paper scales by the ratio of the actuators' nominal maximum torques; with
    currents on both sides that is ``(tau_l / tau_f) * (kt_f / kt_l)``, the ratio
    of the stall currents. Identical motors give 1. A joint driven by ``servos`` motors
    (a primary and its shadows) has that many times one motor's torque.
    """
    n = len(leader_models)
    ls = leader_servos if leader_servos is not None else [1] * n
    fs = follower_servos if follower_servos is not None else [1] * n
    out = []
    for lm, fm, nl, nf in zip(leader_models, follower_models, ls, fs):
        lead, foll = get_model(lm), get_model(fm)
        ratio = (nl * lead.stall_torque_n_m / (nf * foll.stall_torque_n_m)) * (
            foll.torque_constant_n_m_per_a / lead.torque_constant_n_m_per_a
        )
        out.append(ratio if math.isfinite(ratio) and ratio > 0 else 1.0)
    return out


def full_current_limit_a(models: Sequence[str], servos: Sequence[int] | None = None) -> np.ndarray:
    """The factory Current Limit of each motor, A.

    A motor that cannot control current (XL430) is gated through Goal PWM instead;
    its limit is the current-equivalent of its factory PWM Limit (stall current times
    the PWM fraction), the same conversion its agent applies. A joint of ``servos``
    motors draws that many times one motor's current.
    """
    out = []
    for m in models:
        model = get_model(m)
        if model.current_unit_a is None or not model.has("current_limit"):
            out.append(model.stall_current_a * model.reg("pwm_limit").default / model.pwm_max_raw)
        else:
            out.append(model.reg("current_limit").default * model.current_unit_a)
    return np.array(out) * np.asarray(servos if servos is not None else [1] * len(out), dtype=float)
