"""Model of a servo's low-level ("edge") controller, vectorised over joints.

This is the controller that runs inside each actuator at the edge rate F2 (the
paper's Fig. 3): a position PID whose output is a current command, limited by
the current limit, or a plain current command. The high level (at F1 < F2)
only writes goals; between writes they are held (zero-order hold), which is
simply what this object does between calls of :meth:`EdgeController.set_goals`.

All quantities are SI per joint: positions in rad, currents in A (the papersim
uses an ideal unit torque constant, so there current and torque coincide), the
gains in A/rad, A/(rad/s) and A/(rad s).

The discretisation of ``C = Kd s + Kp`` is a documented option because it
changes the paper's figures a lot: the derivative acts on the error
(``"error"``, so a step of the goal gives a one-sample kick of area
``Kd * step``) or on the measurement only (``"measurement"``, no kick), either
raw (backward difference) or through a first-order low-pass filter.
"""

from __future__ import annotations

from typing import Literal

import msgspec
import numpy as np

from agents.dynamixel.modes import OperatingMode

DerivativeOn = Literal["error", "measurement"]

_CURRENT = int(OperatingMode.CURRENT)
_CBP = int(OperatingMode.CURRENT_BASED_POSITION)
# Lookup by register value: does this mode close the position loop?
_IS_POSITION_MODE = np.zeros(max(int(m) for m in OperatingMode) + 1, dtype=bool)
_IS_POSITION_MODE[[int(m) for m in OperatingMode if m.controls_position]] = True


class EdgeGains(msgspec.Struct, frozen=True, kw_only=True):
    """Gains and discretisation of the position controller, shared by all joints."""

    kp_a_per_rad: float
    """Proportional gain."""
    kd_a_s_per_rad: float
    """Derivative gain."""
    ki_a_per_rad_s: float = 0.0
    """Integral gain (0 disables the integrator)."""
    derivative_on: DerivativeOn = "error"
    """Differentiate the error ("error") or only the measured position ("measurement")."""
    derivative_filter_hz: float = 0.0
    """Cut-off of a first-order low-pass on the derivative term; 0 means unfiltered."""

    def __post_init__(self) -> None:
        if self.derivative_on not in ("error", "measurement"):
            raise ValueError(f"derivative_on={self.derivative_on!r} is not valid; use 'error' or 'measurement'")
        if self.derivative_filter_hz < 0.0:
            raise ValueError(f"derivative_filter_hz={self.derivative_filter_hz} must be >= 0 (0 = unfiltered)")


def clip_small(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``np.clip`` for the emulator's small arrays without its dispatch overhead (~3 us a call)."""
    return np.minimum(np.maximum(x, lo), hi)


def _per_joint(value: float | np.ndarray, n: int, name: str) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy()
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name} must not be NaN, got {arr}")
    return arr


class EdgeController:
    """Per-joint servo controller: current mode, position modes, current limiter.

    The goals (``mode``, ``goal_position_rad``, ``goal_current_a``) are plain
    arrays that the owner writes (the emulator from its control table, the
    papersim from the control law); :meth:`step` is called once per edge
    period and returns the current command of every joint.

    Per operating mode:

    - ``CURRENT`` (0): ``u = clip(goal_current, +-current_limit)``.
    - ``POSITION`` (3) and ``EXTENDED_POSITION`` (4): ``u = clip(PID, +-current_limit)``.
    - ``CURRENT_BASED_POSITION`` (5): ``u = clip(PID, +-min(|goal_current|, current_limit))``:
      Goal Current is the current limit, the IGBT gate.
    - any other mode: ``u = 0`` (the emulator models PWM and velocity itself).
    """

    def __init__(
        self,
        n_joints: int,
        gains: EdgeGains,
        current_limit_a: float | np.ndarray,
        *,
        kp_a_per_rad: float | np.ndarray | None = None,
        kd_a_s_per_rad: float | np.ndarray | None = None,
        ki_a_per_rad_s: float | np.ndarray | None = None,
        implicit_derivative: bool = False,
    ) -> None:
        if n_joints < 1:
            raise ValueError(f"n_joints must be >= 1, got {n_joints}")
        self.n_joints = n_joints
        self.gains = gains
        self.kp = _per_joint(gains.kp_a_per_rad if kp_a_per_rad is None else kp_a_per_rad, n_joints, "kp")
        self.kd = _per_joint(gains.kd_a_s_per_rad if kd_a_s_per_rad is None else kd_a_s_per_rad, n_joints, "kd")
        self.ki = _per_joint(gains.ki_a_per_rad_s if ki_a_per_rad_s is None else ki_a_per_rad_s, n_joints, "ki")
        if implicit_derivative and (gains.derivative_on != "measurement" or gains.derivative_filter_hz > 0.0):
            raise ValueError("implicit_derivative needs derivative_on='measurement' without a filter")
        self.implicit_derivative = implicit_derivative
        self.damping_a_s_per_rad = np.zeros(n_joints)
        """With ``implicit_derivative``: the D gain of every joint whose output was not
        saturated in the last step; its ``-Kd dq`` is then left out of :attr:`u_a` for the
        physics to apply on the end-of-step velocity (a servo loop faster than our step)."""
        self.current_limit_a = _per_joint(current_limit_a, n_joints, "current_limit_a")
        if np.any(self.current_limit_a < 0):
            raise ValueError(f"current_limit_a must be >= 0, got {self.current_limit_a}")
        self.mode = np.full(n_joints, int(OperatingMode.POSITION), dtype=np.int64)
        self.goal_position_rad = np.zeros(n_joints)
        self.goal_current_a = np.zeros(n_joints)
        self.u_a = np.zeros(n_joints)
        """The last current command, one per joint."""
        self._prev_error = np.zeros(n_joints)
        self._prev_position = np.zeros(n_joints)
        self._derivative = np.zeros(n_joints)
        self._integral = np.zeros(n_joints)
        self._primed = False

    def reset(self, position_rad: np.ndarray, index: np.ndarray | slice | int | None = None) -> None:
        """Forget the controller's memory so the next step has no derivative kick.

        ``index`` limits the reset to some joints (``position_rad`` is then still the
        full per-joint array); the others keep their state.
        """
        y = np.asarray(position_rad, dtype=np.float64)
        if index is not None and self._primed:
            sel = index
            self._prev_position[sel] = y[sel]
            self._prev_error[sel] = self.goal_position_rad[sel] - y[sel]
            self._derivative[sel] = 0.0
            self._integral[sel] = 0.0
            self.u_a[sel] = 0.0
            return
        # In place: the emulator's compiled physics core holds these arrays (agents/sim/physics.py).
        self._prev_position[:] = y
        self._prev_error[:] = self.goal_position_rad - y
        self._derivative[:] = 0.0
        self._integral[:] = 0.0
        self.u_a[:] = 0.0
        self._primed = True

    def set_goals(
        self,
        *,
        mode: np.ndarray | int | None = None,
        goal_position_rad: np.ndarray | None = None,
        goal_current_a: np.ndarray | None = None,
        index: np.ndarray | slice | None = None,
    ) -> None:
        """Write new goals (all joints, or those in ``index``); held until the next write."""
        sel = slice(None) if index is None else index
        if mode is not None:
            self.mode[sel] = mode
        if goal_position_rad is not None:
            self.goal_position_rad[sel] = goal_position_rad
        if goal_current_a is not None:
            self.goal_current_a[sel] = goal_current_a

    def step(self, position_rad: np.ndarray, dt_s: float) -> np.ndarray:
        """Advance one edge period given the measured positions; return the current command."""
        y = position_rad
        if not self._primed:
            self.reset(y)
        error = self.goal_position_rad - y
        if self.gains.derivative_on == "error":
            raw = (error - self._prev_error) / dt_s
        else:
            raw = (self._prev_position - y) / dt_s
        cutoff = self.gains.derivative_filter_hz
        if cutoff > 0.0:
            a = (2.0 * np.pi * cutoff * dt_s) / (1.0 + 2.0 * np.pi * cutoff * dt_s)
            self._derivative += a * (raw - self._derivative)
        else:
            self._derivative = raw
        self._prev_error = error
        self._prev_position = y.copy()

        mode = self.mode
        limit = np.where(
            mode == _CBP, np.minimum(np.abs(self.goal_current_a), self.current_limit_a), self.current_limit_a
        )
        pid = self.kp * error + self.kd * self._derivative + self._integral
        u_position = clip_small(pid, -limit, limit)
        # Integrate only while the output is not saturated (conditional anti-windup).
        in_position = _IS_POSITION_MODE[mode]
        unsaturated = np.abs(pid) < limit
        self._integral = np.where(in_position, self._integral + np.where(unsaturated, self.ki * error * dt_s, 0.0), 0.0)
        if self.implicit_derivative:
            linear = in_position & unsaturated
            self.damping_a_s_per_rad = np.where(linear, self.kd, 0.0)
            u_position = np.where(linear, pid - self.kd * self._derivative, u_position)
        u_current = clip_small(self.goal_current_a, -self.current_limit_a, self.current_limit_a)
        self.u_a = np.where(in_position, u_position, np.where(mode == _CURRENT, u_current, 0.0))
        return self.u_a
