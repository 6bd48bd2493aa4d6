"""A policy's targets turned into the follower's goal at the coordinator's rate (pure logic, no I/O).

A policy (``igbt rollout``, the LeRobot plugin's ``send_action``) sends targets at its own rate,
10-50 Hz; the follower's agent takes a goal every tick, 100 Hz-1 kHz. Sent as they come, the
targets would be steps. :class:`PolicyTrack` makes a continuous path of them:

- **First-order hold, one period late.** Each new target starts a segment from where the path is
  now to the target, covered in one policy period (``PolicyAction.rate_hz``, or the period between
  arrivals when the sender gives none). The path reaches each target one period after it arrived,
  when the next one is due; a late or early target bends the path, it never makes it jump.
- **Start-pose guard.** The first target (and the first after a deadman) is checked against the
  follower's present position: farther than the follower's ``max_ramp_rad`` on any joint, or
  outside its joint limits, it is refused (the follower keeps holding, the reason says which
  joint). Farther than ``start_tolerance_rad``: the goal ramps from the present position toward
  the path at the follower's ``ramp_speed_rad_s`` and tracks once it has caught up.
- **Clamps.** Every goal is within the follower's joint limits and moves at most
  ``max_speed_rad_s`` from the previous one (the agent clamps again: this is not its safety, only
  the same rules one step earlier, so that the path the agent gets is the path it writes).
- **After a hold** (a stale state, a stop: :meth:`PolicyTrack.interrupt`) the goal starts again
  from the follower's position, with the same ramp when the path has moved away meanwhile.
- **Policy deadman.** No fresh target for ``timeout_s``: :meth:`PolicyTrack.goal` says hold, with
  the reason; the coordinator sends the follower its hold (the agent holds where it is).

:class:`Approach` is the same bounded-speed catch-up on its own: the coordinator runs the
follower's teleop goal through it after a policy hands back, so the follower does not jump to a
leader that lagged behind it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agents.config import ArmConfig

DEFAULT_TIMEOUT_S = 0.25
"""The policy deadman: the follower holds when no policy action arrived for this long."""
DEFAULT_LEADER_CURRENT_FRACTION = 0.15
"""In policy source the leader mirrors the follower with this share of its full current limit:
enough to follow on a free arm, little enough for an operator's hand to stop it."""
MIN_PERIOD_S = 1e-3
DEFAULT_TAKEOVER_FRACTION = 0.9
"""Takeover: the leader's current above this share of the mirror's commanded limit (its low limit
plus its modelled gravity at its pose): the mirror pushes nearly as hard as it may and still loses,
a hand holds the leader. The measured current, not its excess over a gravity model: a model that
overrates the leader's weight (an emulated leader without gravity, a real one its gearbox holds)
would otherwise read as a hand on every joint it loads ..."""
TAKEOVER_HOLD_S = 0.1
"""... for this long, while the leader is ..."""
TAKEOVER_GAP_RAD = 0.1
"""... this far from the follower (``|beta q_l - q_f|``) on the same joint, means the operator moves
the leader against the policy (a leader that only works to keep up is close to the follower)."""


@dataclass(frozen=True)
class PolicySettings:
    """How the coordinator runs a pair in policy source (defaults: the module's constants)."""

    timeout_s: float = DEFAULT_TIMEOUT_S
    leader_current_fraction: float = DEFAULT_LEADER_CURRENT_FRACTION
    takeover_fraction: float = DEFAULT_TAKEOVER_FRACTION
    """Of the leader's policy-source current limit: the takeover threshold (0: no detection)."""
    takeover_hold_s: float = TAKEOVER_HOLD_S
    takeover_gap_rad: float = TAKEOVER_GAP_RAD

    def __post_init__(self) -> None:
        if not 0.0 < self.timeout_s <= 10.0:
            raise ValueError(f"timeout_s must be in (0, 10], got {self.timeout_s}")
        if not 0.0 <= self.leader_current_fraction <= 1.0:
            raise ValueError(f"leader_current_fraction must be in [0, 1], got {self.leader_current_fraction}")


@dataclass(frozen=True)
class FollowerLimits:
    """The follower's rules that the path obeys, from its arm config."""

    names: tuple[str, ...]
    min_rad: np.ndarray
    max_rad: np.ndarray
    max_speed_rad_s: float
    ramp_speed_rad_s: float
    start_tolerance_rad: float
    max_ramp_rad: float

    @classmethod
    def of(cls, arm: ArmConfig) -> FollowerLimits:
        return cls(
            tuple(arm.joint_names),
            np.array([j.min_rad for j in arm.bus.joints], dtype=float),
            np.array([j.max_rad for j in arm.bus.joints], dtype=float),
            float(arm.max_speed_rad_s),
            float(min(arm.ramp_speed_rad_s, arm.max_speed_rad_s)),
            float(arm.start_tolerance_rad),
            float(arm.max_ramp_rad),
        )

    def clip(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.min_rad, self.max_rad)


class Approach:
    """A goal that moves toward a moving target at most ``speed_rad_s`` until it has caught up (a
    target that runs away faster than that is followed at that speed until it turns)."""

    def __init__(self, start: np.ndarray, speed_rad_s: float, t: float) -> None:
        self.goal = np.array(start, dtype=float)
        self.speed = speed_rad_s
        self.t = t
        self.done = False

    def step(self, target: np.ndarray, t: float) -> np.ndarray:
        """The goal at ``t`` toward ``target``; once it reached it, ``target`` itself."""
        dt = max(0.0, t - self.t)
        self.t = t
        if self.done:
            self.goal = np.array(target, dtype=float)
            return self.goal
        lim = self.speed * dt
        gap = target - self.goal
        if np.all(np.abs(gap) <= lim):  # caught up within this step: on the target from now on
            self.done = True
            self.goal = np.array(target, dtype=float)
        else:
            self.goal = self.goal + np.clip(gap, -lim, lim)
        return self.goal


class PolicyTrack:
    """One follower's path from a policy's targets; see the module docstring.

    :meth:`offer` takes a target (returns "" or the counter key of why it was refused);
    :meth:`goal` gives the goal at a time, or None and why the follower must hold. Times are
    ``time.monotonic()`` seconds.
    """

    def __init__(self, limits: FollowerLimits, settings: PolicySettings) -> None:
        self.limits = limits
        self.settings = settings
        self.n = len(limits.names)
        self.taken = 0
        """Targets taken since this track was made (``actions`` counts since the last start)."""
        self.reset()

    def reset(self) -> None:
        """Forget every target: the next one is a first target again (start-pose guard)."""
        self._t_rx = -math.inf
        self._seg: tuple[np.ndarray, np.ndarray, float, float] | None = None
        self._period_s = 0.0
        self._rate_hz = 0.0
        self._out: np.ndarray | None = None
        self._t_out = 0.0
        self._approach: Approach | None = None
        self._rebase = False
        self.refused = ""
        self.actions = 0

    def interrupt(self) -> None:
        """The follower was held meanwhile (a stale state, a stop): the next goal starts from where
        it is, ramping to the path when that is farther than ``start_tolerance_rad``."""
        self._rebase = True

    # -- input -----------------------------------------------------------------------------------
    def fresh(self, t: float) -> bool:
        return t - self._t_rx <= self.settings.timeout_s

    def offer(self, target_rad: list[float] | np.ndarray, rate_hz: float, t: float, q_rad: np.ndarray) -> str:
        """Take a policy target that arrived at ``t`` while the follower is at ``q_rad``."""
        target = np.asarray(target_rad, dtype=float)
        if target.shape != (self.n,) or not np.all(np.isfinite(target)):
            return "unusable"
        lim = self.limits
        first = self._seg is None or not self.fresh(t)
        if first:
            self.reset()
            why = self._start_refused(target, np.asarray(q_rad, dtype=float))
            if why:
                self.refused = why
                return "start_refused"
        period = 1.0 / rate_hz if rate_hz > 0 else (t - self._t_rx if not first else 0.0)
        if period <= 0.0 or not math.isfinite(period):
            period = self._period_s or self.settings.timeout_s / 4
        period = min(max(period, MIN_PERIOD_S), self.settings.timeout_s)
        self._period_s = period if rate_hz > 0 or first else 0.7 * self._period_s + 0.3 * period
        self._rate_hz = 1.0 / self._period_s
        goal = lim.clip(target)
        if first:
            q = lim.clip(np.asarray(q_rad, dtype=float))
            if np.any(np.abs(goal - q) > lim.start_tolerance_rad):
                self._seg = (goal, goal, t, self._period_s)  # ramp to the target, then track
                self._approach = Approach(q, lim.ramp_speed_rad_s, t)
            else:
                self._seg = (q, goal, t, self._period_s)
            self._out, self._t_out = q, t
        else:
            self._seg = (self._path(t), goal, t, self._period_s)
        self._t_rx = t
        self.actions += 1
        self.taken += 1
        return ""

    def _start_refused(self, target: np.ndarray, q: np.ndarray) -> str:
        lim = self.limits
        outside = np.flatnonzero((target < lim.min_rad) | (target > lim.max_rad))
        if outside.size:
            joints = ", ".join(
                f"{lim.names[k]} to {target[k]:+.2f} rad (limits {lim.min_rad[k]:+.2f}..{lim.max_rad[k]:+.2f})"
                for k in outside
            )
            return f"first policy target refused: {joints}, outside the follower's joint limits"
        far = np.flatnonzero(np.abs(target - q) > lim.max_ramp_rad)
        if far.size:
            joints = ", ".join(f"{lim.names[k]} ({target[k] - q[k]:+.2f} rad)" for k in far)
            return (
                f"first policy target refused: farther than max_ramp_rad = {lim.max_ramp_rad:g} rad from the "
                f"follower at {joints}; start the policy nearer the follower's pose"
            )
        return ""

    # -- output ----------------------------------------------------------------------------------
    def _path(self, t: float) -> np.ndarray:
        assert self._seg is not None
        p0, p1, t0, period = self._seg
        return p0 + (p1 - p0) * min(1.0, max(0.0, (t - t0) / period))

    def goal(self, t: float, q_rad: np.ndarray | None = None) -> tuple[np.ndarray | None, str]:
        """The follower's goal at ``t`` (``q_rad``: where it is now), or (None, why it must hold)."""
        if self.refused:
            return None, self.refused
        if self._seg is None or self._out is None:
            return None, "policy: waiting for its first action"
        if not self.fresh(t):
            return None, (
                f"policy deadman: no policy action for {(t - self._t_rx) * 1e3:.0f} ms "
                f"(timeout {self.settings.timeout_s * 1e3:.0f} ms), the follower holds"
            )
        path = self._path(t)
        lim = self.limits
        if self._rebase and q_rad is not None:
            q = lim.clip(np.asarray(q_rad, dtype=float))
            self._out, self._t_out, self._rebase = q, t, False
            if np.any(np.abs(lim.clip(path) - q) > lim.start_tolerance_rad):
                self._approach = Approach(q, lim.ramp_speed_rad_s, t)
        if self._approach is not None:
            path = self._approach.step(path, t)
            if self._approach.done:
                self._approach = None
        step = lim.max_speed_rad_s * max(0.0, t - self._t_out)
        out = lim.clip(self._out + np.clip(path - self._out, -step, step))
        self._out, self._t_out = out, t
        return out, ""

    def describe(self, t: float) -> str:
        """What the policy input does now, for the status."""
        if self.refused:
            return self.refused
        if self._seg is None:
            return "waiting for the policy's first action"
        if not self.fresh(t):
            return f"deadman: no policy action for {(t - self._t_rx) * 1e3:.0f} ms, the follower holds"
        if self._approach is not None:
            return f"ramping to the policy's first target at {self.limits.ramp_speed_rad_s:g} rad/s"
        return f"tracking at {self._rate_hz:.0f} Hz"


class TakeoverDetector:
    """The operator moving the leader against the policy: on one joint the leader's current above
    its threshold while the leader is more than ``gap_rad`` from the follower, for ``hold_s`` in a
    row. The threshold is ``fraction`` of the mirror's limit passed to :meth:`check`, or per joint
    :attr:`threshold_a` once set (a ControlRequest's; <= 0 never trips). Armed only once the leader
    has stayed within ``gap_rad`` of the follower on every joint for ``hold_s`` after a :meth:`reset`
    (a source switch, a hold): a leader that starts away from the follower, or swings past it on
    the way, works hard to get there, and that is no takeover."""

    def __init__(
        self,
        fraction: float,
        hold_s: float,
        names: tuple[str, ...] | list[str] = (),
        gap_rad: float = TAKEOVER_GAP_RAD,
    ) -> None:
        self.fraction = fraction
        self.threshold_a: np.ndarray | None = None
        """An explicit threshold per joint (A), instead of ``fraction`` of the mirror's limit."""
        self.names = tuple(names)
        self.hold_s = hold_s
        self.gap_rad = gap_rad
        self._since: float | None = None
        self._close_since: float | None = None
        self.armed = False

    def reset(self) -> None:
        self._since = None
        self._close_since = None
        self.armed = False

    def check(self, current_a: np.ndarray, limit_a: np.ndarray, t: float, gap_rad: np.ndarray | None = None) -> str:
        """ "" or why the operator took over; ``limit_a``: the mirror's commanded current limit per
        joint; ``gap_rad``: the leader's distance from the follower per joint (in the follower's
        space; None: not checked)."""
        current = np.abs(np.asarray(current_a, dtype=float))
        threshold = self.threshold_a if self.threshold_a is not None else self.fraction * np.asarray(limit_a)
        over = (threshold > 0) & (current > threshold)
        if gap_rad is not None:
            far = np.abs(np.asarray(gap_rad, dtype=float)) > self.gap_rad
            if not self.armed:
                self._arm(bool(far.any()), t)
                return ""
            over &= far
        if not over.any():
            self._since = None
            return ""
        if self._since is None:
            self._since = t
        if t - self._since < self.hold_s:
            return ""
        k = int(np.flatnonzero(over)[0])
        name = self.names[k] if k < len(self.names) else f"joint {k}"
        of = "" if self.threshold_a is not None else f" ({self.fraction:.0%} of the mirror's {limit_a[k]:.2f} A limit)"
        return (
            f"the operator moved the leader against the policy ({name}: {current[k]:.2f} A above "
            f"{threshold[k]:.2f} A{of}, more than {self.gap_rad:g} rad from the follower, for "
            f"{self.hold_s * 1e3:.0f} ms)"
        )

    def _arm(self, far: bool, t: float) -> None:
        if far:
            self._close_since = None
            return
        if self._close_since is None:
            self._close_since = t
        self.armed = t - self._close_since >= self.hold_s
