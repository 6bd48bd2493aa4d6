"""What an agent actually writes: commands shaped by the arm's safety rules (pure logic).

Every tick the agent hands :class:`GoalShaper` the measured positions and the
latest command that is still fresh (or None). The shaper returns the goals to
write, after these rules:

- No fresh command, a hold request, a stop or a fault: the follower holds the
  position it had when the hold began (full current limit); the leader's gate
  closes (Goal Current 0, Goal Position = where it is), so the operator holds a
  free arm.
- Goal positions are clamped to the joint limits and move at most
  ``min(max_step_rad, max_speed_rad_s / rate_hz)`` a tick from the previous goal,
  whatever the commands ask: a forged or broken stream can neither make the arm
  jump nor move it faster than ``max_speed_rad_s``. Currents are clamped to
  ``[0, limit]`` as a gate and ``[-limit, limit]`` in current mode.
- Engaging (first command, or after any hold): a follower far from its command
  either refuses (keeps holding, naming the joints) or ramps at
  ``ramp_speed_rad_s`` until it is within ``start_tolerance_rad``. A ramp toward a
  target outside the joint limits, or farther than ``max_ramp_rad``, is refused
  with a message and never started.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.config import ArmConfig
from agents.messages import ArmCommand, ServoIntent


@dataclass(frozen=True)
class Goals:
    servo: ServoIntent
    """``position`` (current-limited) or ``current``; the agent maps it to Operating Modes."""
    goal_position_rad: np.ndarray
    goal_current_a: np.ndarray
    holding: bool
    reason: str = ""
    command_seq: int = -1


class GoalShaper:
    """Safety rules of one arm; see the module docstring."""

    def __init__(self, arm: ArmConfig, current_limit_a: np.ndarray) -> None:
        self.arm = arm
        self.is_follower = arm.role == "follower"
        self.dt_s = 1.0 / arm.rate_hz
        self.min_rad = np.array([j.min_rad for j in arm.bus.joints])
        self.max_rad = np.array([j.max_rad for j in arm.bus.joints])
        self.names = arm.joint_names
        self.limit_a = np.nan_to_num(np.asarray(current_limit_a, dtype=float), nan=0.0)
        self.step_rad = min(arm.max_step_rad, arm.max_speed_rad_s * self.dt_s)
        """Largest goal change a tick: the speed limit at the nominal rate (slower ticks move slower)."""
        self.ramp_step_rad = min(arm.ramp_speed_rad_s, arm.max_speed_rad_s) * self.dt_s
        self._hold_q: np.ndarray | None = None
        self._last_goal: np.ndarray | None = None
        self._engaged = False
        self.servo: ServoIntent = "position"

    def hold(self, q_rad: np.ndarray, reason: str) -> Goals:
        """The safe hold of this arm at the measured ``q_rad``."""
        self._engaged = False
        if self._hold_q is None:
            self._hold_q = np.clip(q_rad, self.min_rad, self.max_rad)
        if self.is_follower:
            goal_q, goal_i = self._hold_q, self.limit_a.copy()
        else:
            goal_q, goal_i = np.clip(q_rad, self.min_rad, self.max_rad), np.zeros_like(q_rad)
            self._hold_q = goal_q
        self._last_goal = goal_q
        return Goals(self.servo, goal_q, goal_i, True, reason)

    def shape(self, q_rad: np.ndarray, cmd: ArmCommand | None, *, why_not: str = "") -> Goals:
        """Goals for this tick from the measured positions and the latest fresh command."""
        if cmd is None:
            return self.hold(q_rad, why_not or "no fresh command")
        if cmd.hold:
            return self.hold(q_rad, "hold requested by the coordinator")
        servo = cmd.servo
        if servo not in ("position", "current"):
            return self.hold(q_rad, f"servo {servo!r} is not used by teleoperation")
        if servo == "current" and self.is_follower:
            return self.hold(q_rad, "a follower never runs as a current servo")
        asked = np.asarray(cmd.goal_position_rad, dtype=float)
        target = np.clip(asked, self.min_rad, self.max_rad)
        if not self._engaged:
            far = np.abs(target - q_rad) > self.arm.start_tolerance_rad
            if self.is_follower and far.any():
                if self.arm.start == "refuse":
                    joints = ", ".join(
                        f"{self.names[k]} ({target[k] - q_rad[k]:+.2f} rad)" for k in np.flatnonzero(far)
                    )
                    return self.hold(
                        q_rad,
                        f"follower far from the leader at {joints}; move the leader to the follower (start = 'refuse')",
                    )
                refused = self._ramp_refused(q_rad, asked)
                if refused:
                    return self.hold(q_rad, refused)
                return self._ramp(q_rad, target, cmd)
            self._engaged = True
        base = q_rad if self._last_goal is None else self._last_goal
        step = self.step_rad
        goal_q = np.clip(target, base - step, base + step)
        self._last_goal = goal_q
        self._hold_q = None
        if servo == "current":
            goal_i = np.clip(np.asarray(cmd.goal_current_a, dtype=float), -self.limit_a, self.limit_a)
        else:
            goal_i = np.clip(np.asarray(cmd.goal_current_a, dtype=float), 0.0, self.limit_a)
        self.servo = servo
        return Goals(servo, goal_q, goal_i, False, "", cmd.seq)

    def _ramp_refused(self, q_rad: np.ndarray, asked: np.ndarray) -> str:
        """Why a ramp from ``q_rad`` toward ``asked`` must not start ("" when it may)."""
        outside = np.flatnonzero((asked < self.min_rad) | (asked > self.max_rad))
        if outside.size:
            joints = ", ".join(
                f"{self.names[k]} to {asked[k]:+.2f} rad (limits {self.min_rad[k]:+.2f}..{self.max_rad[k]:+.2f})"
                for k in outside
            )
            return (
                f"ramp refused: the leader asks for {joints}, outside the follower's joint limits; "
                "bring the leader back within them"
            )
        far = np.flatnonzero(np.abs(asked - q_rad) > self.arm.max_ramp_rad)
        if far.size:
            joints = ", ".join(f"{self.names[k]} ({asked[k] - q_rad[k]:+.2f} rad)" for k in far)
            return (
                f"ramp refused: the leader is farther than max_ramp_rad = {self.arm.max_ramp_rad:g} rad "
                f"from the follower at {joints}; move the leader toward the follower"
            )
        return ""

    def _ramp(self, q_rad: np.ndarray, target: np.ndarray, cmd: ArmCommand) -> Goals:
        base = q_rad if self._last_goal is None else self._last_goal
        step = self.ramp_step_rad
        goal_q = np.clip(target, base - step, base + step)
        self._last_goal = goal_q
        self._hold_q = None
        if np.all(np.abs(target - goal_q) <= self.arm.start_tolerance_rad):
            self._engaged = True
        far = [self.names[k] for k in np.flatnonzero(np.abs(target - q_rad) > self.arm.start_tolerance_rad)]
        return Goals("position", goal_q, self.limit_a.copy(), True, f"ramping to the leader: {', '.join(far)}", cmd.seq)
