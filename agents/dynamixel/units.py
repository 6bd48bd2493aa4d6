"""Raw register units <-> SI, vectorised over the joints of one bus.

This is the one place where ticks, velocity units, current units, load and PWM
units turn into radians, rad/s, amperes, percent and duty fractions. Every
factor is read from the motor table (agents/dynamixel/table.py); nothing here
branches on a model name.

Conventions (see JointConfig): ``q_rad = sign * (motor_rad - offset_rad)`` with
``motor_rad = (ticks - zero_tick) * 2*pi / ticks_per_rev``; velocity, current,
load and PWM are multiplied by ``sign``. Joints without current sensing carry
NaN as their current unit (and their current reads NaN); joints without Present
Load carry NaN as their load unit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from agents.dynamixel.config import JointConfig
from agents.dynamixel.table import MotorModel, get_model

_TWO_PI = 2.0 * math.pi


def to_signed(raw: np.ndarray, size_bytes: int) -> np.ndarray:
    """Two's-complement decode of unsigned ``size_bytes``-wide register values."""
    bits = 8 * size_bytes
    raw = np.asarray(raw, dtype=np.int64) & ((1 << bits) - 1)
    return np.where(raw >= (1 << (bits - 1)), raw - (1 << bits), raw)


def to_unsigned(value: np.ndarray, size_bytes: int) -> np.ndarray:
    """Two's-complement encode of signed values into ``size_bytes``-wide raw values."""
    return np.asarray(value, dtype=np.int64) & ((1 << (8 * size_bytes)) - 1)


def finite_or_zero(values: np.ndarray) -> np.ndarray:
    """``values`` as floats with NaN and infinities replaced by 0 (``np.nan_to_num`` costs ~40 us a call)."""
    x = np.asarray(values, dtype=float)
    return np.where(np.isfinite(x), x, 0.0)


class JointUnits:
    """Per-joint conversion factors for one bus, as numpy arrays of shape (n,)."""

    def __init__(self, joints: Sequence[JointConfig], models: Sequence[MotorModel] | None = None):
        if models is None:
            models = [get_model(j.model) for j in joints]
        self.n = len(joints)
        self.sign = np.array([float(j.sign) for j in joints])
        self.offset_rad = np.array([float(j.offset_rad) for j in joints])
        self.min_rad = np.array([float(j.min_rad) for j in joints])
        self.max_rad = np.array([float(j.max_rad) for j in joints])
        self.ticks_per_rev = np.array([float(m.position_ticks_per_rev) for m in models])
        self.zero_tick = np.array([float(m.position_zero_tick) for m in models])
        self.rad_per_tick = _TWO_PI / self.ticks_per_rev
        self.velocity_unit_rad_s = np.array([float(m.velocity_unit_rad_s) for m in models])
        # A joint driven by several servos (a primary and its shadows) draws that many times the
        # primary's current: currents in and out are the joint's.
        self.servos = np.array([float(j.servos) for j in joints])
        self.current_unit_a = (
            np.array([np.nan if m.current_unit_a is None else float(m.current_unit_a) for m in models]) * self.servos
        )
        self.load_unit_percent = np.array(
            [np.nan if m.load_unit_percent is None else float(m.load_unit_percent) for m in models]
        )
        self.pwm_unit_frac = np.array([float(m.pwm_unit_percent) / 100.0 for m in models])
        self.measures_current = ~np.isnan(self.current_unit_a)
        # The tick's conversions folded into one multiply (and one add) each: a numpy operation on
        # a few joints costs about 2 us here, whatever its size (docs/performance.md).
        self._rad_per_raw = self.sign * self.rad_per_tick
        self._rad_at_raw0 = -self.sign * (self.zero_tick * self.rad_per_tick + self.offset_rad)
        self._raw_per_rad = self.sign / self.rad_per_tick
        self._raw_at_rad0 = self.offset_rad / self.rad_per_tick + self.zero_tick
        self._rad_s_per_raw = self.sign * self.velocity_unit_rad_s
        self._a_per_raw = self.sign * self.current_unit_a
        sensed_unit_a = np.where(self.measures_current, self.current_unit_a, 1.0)
        self._raw_per_a = np.where(self.measures_current, self.sign / sensed_unit_a, 0.0)  # 0: no current control
        self._percent_per_raw = self.sign * self.load_unit_percent
        self._percent_per_raw_unsensed = np.where(self.measures_current, np.nan, self._percent_per_raw)
        self._raw_per_pwm_frac = self.sign / self.pwm_unit_frac

    # -- position -------------------------------------------------------------
    def ticks_to_rad(self, ticks: np.ndarray) -> np.ndarray:
        """Present/Goal Position ticks (signed) -> joint angle, rad."""
        return np.asarray(ticks) * self._rad_per_raw + self._rad_at_raw0

    def rad_to_ticks(self, q_rad: np.ndarray) -> np.ndarray:
        """Joint angle, rad -> nearest position tick (int64, may be negative in extended mode)."""
        return np.rint(np.asarray(q_rad, dtype=float) * self._raw_per_rad + self._raw_at_rad0).astype(np.int64)

    def raw_bounds(self, lo_rad: np.ndarray, hi_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tick bounds of joint angles in [lo_rad, hi_rad] (ordered: a sign -1 joint swaps them).

        ``rad_to_ticks`` is monotonic per joint, so clamping in ticks to these bounds is clamping in
        radians first: ``rad_to_ticks(clip(q, lo, hi)) == clip(rad_to_ticks(q), *raw_bounds(lo, hi))``.
        """
        a, b = self.rad_to_ticks(lo_rad), self.rad_to_ticks(hi_rad)
        return np.minimum(a, b), np.maximum(a, b)

    def clamp_rad(self, q_rad: np.ndarray) -> np.ndarray:
        """Clamp joint angles to the configured joint limits."""
        return np.clip(np.asarray(q_rad, dtype=float), self.min_rad, self.max_rad)

    # -- velocity -------------------------------------------------------------
    def raw_to_rad_s(self, raw: np.ndarray) -> np.ndarray:
        """Present Velocity (signed units) -> joint velocity, rad/s."""
        return np.asarray(raw) * self._rad_s_per_raw

    def rad_s_to_raw(self, dq_rad_s: np.ndarray) -> np.ndarray:
        return np.rint(self.sign * np.asarray(dq_rad_s, dtype=float) / self.velocity_unit_rad_s).astype(np.int64)

    # -- current / load -------------------------------------------------------
    def raw_to_current_a(self, raw: np.ndarray) -> np.ndarray:
        """Present/Goal Current (signed units) -> amperes; NaN where the motor has no sensing."""
        return np.asarray(raw) * self._a_per_raw

    def current_a_to_raw(self, current_a: np.ndarray) -> np.ndarray:
        """Amperes -> Goal Current units (0 for motors without current control)."""
        return np.rint(finite_or_zero(current_a) * self._raw_per_a).astype(np.int64)

    def raw_to_load_percent(self, raw: np.ndarray) -> np.ndarray:
        """Present Load (signed units) -> percent of the maximum torque; NaN where not reported."""
        return np.asarray(raw) * self._percent_per_raw

    def raw_to_load_percent_unsensed(self, raw: np.ndarray) -> np.ndarray:
        """Present Load -> percent on the joints without current sensing; NaN on the others."""
        return np.asarray(raw) * self._percent_per_raw_unsensed

    # -- PWM ------------------------------------------------------------------
    def raw_to_pwm_frac(self, raw: np.ndarray) -> np.ndarray:
        """Goal/Present PWM (signed units) -> duty fraction in [-1, 1]."""
        return self.sign * np.asarray(raw, dtype=float) * self.pwm_unit_frac

    def pwm_frac_to_raw(self, pwm_frac: np.ndarray) -> np.ndarray:
        return np.rint(np.asarray(pwm_frac, dtype=float) * self._raw_per_pwm_frac).astype(np.int64)

    # -- goals ------------------------------------------------------------------
    def goal_scale(self, register: str) -> tuple[np.ndarray, np.ndarray]:
        """``(gain, bias)`` of a goal register: raw = value * gain + bias, rounded (clamped to the
        register's bounds first: agents/dynamixel/goal_codec.py). Goal Position from radians,
        Goal Current from amperes (gain 0 on joints without current control), Goal PWM from a
        duty fraction; the same conversions as :meth:`rad_to_ticks`, :meth:`current_a_to_raw` and
        :meth:`pwm_frac_to_raw`."""
        zero = np.zeros(self.n)
        if register == "goal_position":
            return self._raw_per_rad, self._raw_at_rad0
        if register == "goal_current":
            return self._raw_per_a, zero
        if register == "goal_pwm":
            return self._raw_per_pwm_frac, zero
        raise ValueError(f"no SI scale for register {register!r}: goal_position, goal_current or goal_pwm")
