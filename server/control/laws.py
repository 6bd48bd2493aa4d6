"""The three bilateral control laws of the paper (Sec. III, Eq. 1-6), pure and vectorised.

Per joint, with ``y`` the positions, ``u_f`` the follower's control input (on
hardware: its measured Present Current), ``alpha`` the force scale, ``beta``
the position scale and ``u_ff`` the follower's feedforward (gravity, friction):

- SPBT: both arms are position servos with full limits; the leader tracks
  ``y_f / beta``, the follower tracks ``beta * y_l``.
- FRBT: the leader is a current servo driven by ``-alpha (u_f - u_ff)``.
- IGBT: like SPBT, but the leader's control input is clamped symmetrically at
  the gate ``|alpha (u_f - u_ff)|`` (Eq. 5-6). The law asks for a *position servo
  with a current limit*; the agent realises it on a Dynamixel as current-based
  position with Goal Current as the limit, so the clamp itself happens in the
  servo (see :func:`input_gate`, which is that clamp).

Each law returns an :class:`ArmIntent` per arm: the servo it needs (``position``, a
current-limited position servo, or ``current``, a current servo; see
``agents.messages.ServoIntent``), the goal positions and the currents. Nothing here
knows Dynamixel registers; the agent maps intents to Operating Modes
(agents/dynamixel/modes.py). The follower is the same in all three laws: a position
servo with its full current limit, so switching laws never touches the follower.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import numpy as np

from agents.messages import ServoIntent


class ControlMode(str, Enum):
    """The bilateral control law in force."""

    SPBT = "spbt"
    """Symmetric position-based bilateral teleoperation."""
    FRBT = "frbt"
    """Force-reflecting bilateral teleoperation (leader in current mode)."""
    IGBT = "igbt"
    """Input-gated bilateral teleoperation (the paper's method)."""

    @classmethod
    def parse(cls, value: str) -> ControlMode:
        try:
            return cls(value.lower())
        except ValueError:
            valid = ", ".join(m.value for m in cls)
            raise ValueError(f"unknown control mode {value!r}; valid modes: {valid}") from None

    @property
    def leader_servo(self) -> ServoIntent:
        """The servo the leader must be under this law."""
        return "current" if self is ControlMode.FRBT else "position"


FOLLOWER_SERVO: ServoIntent = "position"


class ArmReading(NamedTuple):
    """The latest measured state of one arm that a law needs, one entry per joint (SI units).
    (Named tuples, not frozen dataclasses: made twice per command, at a third of the cost.)"""

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    current_a: np.ndarray


class ArmIntent(NamedTuple):
    """What one arm's servos are to do for the next high-level period."""

    servo: ServoIntent
    goal_position_rad: np.ndarray
    goal_current_a: np.ndarray
    """A ``current`` servo: the current to apply; a ``position`` servo: its current limit."""


@dataclass(frozen=True)
class CouplingParams:
    """Per-joint scales and the servos' full current limits."""

    alpha: np.ndarray
    """Force scale: leader current per unit follower current."""
    beta: np.ndarray
    """Position scale: follower position per unit leader position."""
    leader_current_limit_a: np.ndarray
    follower_current_limit_a: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.alpha)
        for name in ("beta", "leader_current_limit_a", "follower_current_limit_a"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} joints, alpha has {n}")
        if np.any(self.beta == 0) or not np.all(np.isfinite(self.beta)):
            raise ValueError(f"beta must be finite and non-zero per joint, got {self.beta}")
        if not np.all(np.isfinite(self.alpha)):
            raise ValueError(f"alpha must be finite per joint, got {self.alpha}")

    @classmethod
    def uniform(
        cls,
        n_joints: int,
        *,
        alpha: float = 1.0,
        beta: float = 1.0,
        leader_current_limit_a: float = np.inf,
        follower_current_limit_a: float = np.inf,
    ) -> CouplingParams:
        full = np.ones(n_joints)
        return cls(alpha * full, beta * full, leader_current_limit_a * full, follower_current_limit_a * full)


def gate_limit(u_f: np.ndarray, u_ff: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """The IGBT gate ``|u_f*| = |alpha (u_f - u_ff)|`` (Eq. 5), per joint."""
    return np.abs(alpha * (u_f - u_ff))


def input_gate(u_l: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Eq. 6: clamp the leader's input symmetrically to ``[-limit, +limit]``."""
    return np.clip(u_l, -limit, limit)


def compute_commands(
    mode: ControlMode,
    leader: ArmReading,
    follower: ArmReading,
    params: CouplingParams,
    u_ff: np.ndarray | None = None,
) -> tuple[ArmIntent, ArmIntent]:
    """Both arms' commands for one high-level tick: ``(leader, follower)``.

    ``follower.current_a`` stands in for the follower's control input ``u_f``
    (the paper's Sec. IV-B); ``u_ff`` is the follower's feedforward current
    (zeros when omitted).
    """
    ff = np.zeros_like(follower.current_a) if u_ff is None else u_ff
    follower_cmd = ArmIntent(
        servo=FOLLOWER_SERVO,
        goal_position_rad=params.beta * leader.q_rad,
        goal_current_a=params.follower_current_limit_a,
    )
    leader_goal_rad = follower.q_rad / params.beta
    if mode is ControlMode.SPBT:
        leader_current = params.leader_current_limit_a
    elif mode is ControlMode.IGBT:
        leader_current = np.minimum(gate_limit(follower.current_a, ff, params.alpha), params.leader_current_limit_a)
    elif mode is ControlMode.FRBT:
        leader_current = np.clip(
            -params.alpha * (follower.current_a - ff), -params.leader_current_limit_a, params.leader_current_limit_a
        )
    else:  # pragma: no cover - ControlMode is closed
        raise ValueError(f"unknown control mode {mode!r}")
    leader_cmd = ArmIntent(
        servo=mode.leader_servo,
        goal_position_rad=leader_goal_rad,
        goal_current_a=leader_current,
    )
    return leader_cmd, follower_cmd
