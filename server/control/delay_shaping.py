"""Delay-aware IGBT (issue 16 part 4): shape the leader's gate with the measured one-way delay.

Plain IGBT clamps the leader's position servo at the gate ``|alpha (u_f - u_ff)|`` (Eq. 5-6),
the follower's control input as it was one network delay ago. When the gate binds, the leader
feels a *delayed* copy of the follower's effort, like FRBT; if that effort carries fast content
(the follower's derivative kicks at each goal step, an oscillation in contact), the delayed copy
pumps energy into the leader and the pair settles into a limit cycle at the wall
(docs/delay.md has the stability maps).

The delay-aware variant changes only the gate, with the round-trip delay
``T = d_lf + d_fl`` (both one-way delays, as the coordinator measures them):

- **gate gain** ``g(T) = 1 + min(1, T / GAIN_FULL_AT_S)``: the gate opens wider than the
  follower's effort, so in contact the leader's *own* (damped) position loop renders the
  contact rather than the clamp, which is where the delayed force feedback comes in;
- **gate low-pass** with time constant ``tau(T) = TAU_PER_ROUND_TRIP * T``: the gate follows
  the follower's effort averaged over several round trips, so the fast part that the delay
  turns into negative damping never reaches the leader, while a sustained contact force does.

At 0 ms both are the identity (``g = 1``, ``tau = 0``): plain IGBT, bit for bit. Both grow
monotonically with the delay. SPBT and FRBT are left as they are (the shaping acts on the gate,
which only IGBT has).

How the coordinator will call it (not wired yet; see the report of issue 16 part 4)::

    gate = DelayAwareGate(n_joints)                      # one per pair, kept across ticks
    ...
    leader_cmd, follower_cmd = compute_commands(mode, leader, follower, params, u_ff)
    shaping = shaping_for(mode, measured_one_way_ms, rate_hz)  # or return_delay_ms=... if asymmetric
    leader_cmd = gate.apply(leader_cmd, shaping)             # identity when shaping.is_identity
    verdict = envelope_verdict(mode, measured_one_way_ms, rate_hz, compensated=True)
    if not verdict.inside:
        status.warning = verdict.message                     # the UI shows it

Nothing here touches Zenoh, the clock or the wire: inputs are the law, the measured one-way
delay(s) in ms and the high-level rate in Hz; outputs are :class:`LeaderShaping` (the shaped
parameters) and :class:`EnvelopeVerdict`.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, fields

import numpy as np

from server.control.laws import ArmIntent, ControlMode

GAIN_FULL_AT_S = 0.010
"""Round trip at which the gate gain reaches its maximum of 2."""
MAX_GATE_GAIN = 2.0
TAU_PER_ROUND_TRIP = 4.0
"""Gate low-pass time constant per second of round trip."""
MAX_DELAY_MS = 1000.0


def _check_delay(name: str, value: float) -> float:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0.0 <= value <= MAX_DELAY_MS):
        raise ValueError(f"{name}={value!r} is not a one-way delay; give 0..{MAX_DELAY_MS:g} ms")
    return float(value)


def _check_rate(rate_hz: float) -> float:
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz={rate_hz!r} must be a positive high-level rate in Hz")
    return float(rate_hz)


@dataclass(frozen=True)
class LeaderShaping:
    """How the delay-aware IGBT shapes the leader's gate; fields may be per-joint arrays."""

    gate_gain: float | np.ndarray = 1.0
    """Factor on the gate ``|alpha (u_f - u_ff)|`` (1 = plain IGBT)."""
    gate_tau_s: float | np.ndarray = 0.0
    """Time constant of the first-order low-pass on the gate (0 = none)."""
    period_s: float | np.ndarray = 1e-3
    """The high-level period the filter is discretised with (1 / rate)."""

    @property
    def is_identity(self) -> bool:
        return bool(np.all(np.asarray(self.gate_gain) == 1.0) and np.all(np.asarray(self.gate_tau_s) == 0.0))

    @property
    def smoothing(self) -> np.ndarray:
        """The filter's coefficient per update, ``T / (T + tau)``: 1 = no filtering."""
        period = np.asarray(self.period_s, dtype=np.float64)
        return period / (period + np.asarray(self.gate_tau_s, dtype=np.float64))

    def select(self, mask: np.ndarray) -> LeaderShaping:
        """The shaping of the runs/joints in ``mask`` (for stacked shapings)."""
        return LeaderShaping(**{f.name: np.asarray(getattr(self, f.name))[mask] for f in fields(self)})


def stack_shaping(items: list[LeaderShaping]) -> LeaderShaping:
    """Scalar shapings of several runs as one with per-run arrays (papersim's vectorised batch)."""
    return LeaderShaping(
        **{f.name: np.array([float(getattr(s, f.name)) for s in items]) for f in fields(LeaderShaping)}
    )


def shaping_for(
    mode: ControlMode | str,
    one_way_delay_ms: float,
    rate_hz: float,
    *,
    return_delay_ms: float | None = None,
) -> LeaderShaping:
    """The leader's gate shaping for ``mode`` at a measured delay and high-level rate.

    ``one_way_delay_ms`` is leader to follower; ``return_delay_ms`` follower to leader (None: the
    same). Identity for SPBT and FRBT and at 0 ms; monotone non-decreasing in the delay.
    """
    mode = ControlMode.parse(mode) if isinstance(mode, str) else mode
    lf = _check_delay("one_way_delay_ms", one_way_delay_ms)
    fl = lf if return_delay_ms is None else _check_delay("return_delay_ms", return_delay_ms)
    period = 1.0 / _check_rate(rate_hz)
    if mode is not ControlMode.IGBT:
        return LeaderShaping(period_s=period)
    round_trip_s = (lf + fl) / 1e3
    gain = 1.0 + (MAX_GATE_GAIN - 1.0) * min(1.0, round_trip_s / GAIN_FULL_AT_S)
    return LeaderShaping(gate_gain=gain, gate_tau_s=TAU_PER_ROUND_TRIP * round_trip_s, period_s=period)


def shape_gate(gate_a: np.ndarray, shaping: LeaderShaping, memory_a: np.ndarray | None) -> np.ndarray:
    """One update of the shaped gate: ``memory + c (g * gate - memory)``, ``c = T / (T + tau)``.

    ``memory_a`` is the previous shaped gate (None: the first update, which starts from the raw
    gate so that switching the shaping on never closes the gate at once).
    """
    target = np.asarray(shaping.gate_gain) * gate_a
    if memory_a is None:
        return np.asarray(target, dtype=np.float64)
    c = shaping.smoothing
    return np.where(c >= 1.0, target, memory_a + c * (target - memory_a))  # exact without filtering


class DelayAwareGate:
    """The stateful part of delay-aware IGBT for one pair: the gate filter's memory, per joint.

    :meth:`apply` takes the leader's :class:`ArmIntent` from
    :func:`server.control.laws.compute_commands` (an IGBT leader's ``goal_current_a`` is the
    gate) and returns it with the gate shaped; call it once per high-level tick, at the rate
    the shaping was made for. A non-IGBT intent or an identity shaping passes through
    unchanged (and resets the memory, so a later switch to IGBT starts from the raw gate).
    """

    def __init__(self, n_joints: int, leader_current_limit_a: np.ndarray | float = np.inf) -> None:
        self.n_joints = n_joints
        self.limit_a = np.broadcast_to(np.asarray(leader_current_limit_a, dtype=np.float64), (n_joints,)).copy()
        self.memory_a: np.ndarray | None = None

    def reset(self) -> None:
        self.memory_a = None

    def apply(self, leader_cmd: ArmIntent, shaping: LeaderShaping) -> ArmIntent:
        if leader_cmd.servo != "position" or shaping.is_identity:
            self.memory_a = None
            return leader_cmd
        shaped = shape_gate(np.asarray(leader_cmd.goal_current_a, dtype=np.float64), shaping, self.memory_a)
        self.memory_a = shaped
        return ArmIntent(leader_cmd.servo, leader_cmd.goal_position_rad, np.minimum(shaped, self.limit_a))


# -- the safe envelope ---------------------------------------------------------------------------
# Largest one-way delay (ms) up to which every delay of the map's grid {0, 5, 10, 20, 30, 50, 75,
# 100} was classified stable, per (law, compensated) and high-level rate, in BOTH papersim
# discretisations (derivative on the measurement and on the error); -1 = not even at 0 ms.
# From `igbt papersim --stability-map` (docs/delay.md, which prints the same table; update both).
SAFE_ENVELOPE_MS: dict[tuple[str, bool], dict[float, float]] = {
    ("spbt", False): {250.0: 100.0, 500.0: 100.0, 1000.0: 100.0},
    ("frbt", False): {250.0: -1.0, 500.0: -1.0, 1000.0: -1.0},
    ("igbt", False): {250.0: 0.0, 500.0: 50.0, 1000.0: 100.0},
    ("igbt", True): {250.0: 100.0, 500.0: 100.0, 1000.0: 100.0},
}
"""(law, delay-aware) -> {high-level rate Hz: largest safe one-way delay ms}."""


@dataclass(frozen=True)
class EnvelopeVerdict:
    inside: bool
    max_safe_delay_ms: float
    """The envelope's bound at this rate (-1: the law was not stable even without delay)."""
    message: str
    """One line for the UI: what was measured, the bound, and what to do."""


def safe_delay_ms(mode: ControlMode | str, rate_hz: float, *, compensated: bool = False) -> float:
    """The largest one-way delay the stability map found safe for ``mode`` at ``rate_hz``.

    Between the mapped rates the lower rate's bound is used (conservative); below the lowest
    mapped rate nothing is known, so -1 (outside); above the highest, the highest's bound.
    SPBT and FRBT have no delay-aware variant: ``compensated`` is ignored for them.
    """
    mode = ControlMode.parse(mode) if isinstance(mode, str) else mode
    rate = _check_rate(rate_hz)
    key = (mode.value, compensated and mode is ControlMode.IGBT)
    table = SAFE_ENVELOPE_MS[key]
    rates = sorted(table)
    i = bisect.bisect_right(rates, rate + 1e-9) - 1
    return -1.0 if i < 0 else table[rates[i]]


def envelope_verdict(
    mode: ControlMode | str, one_way_delay_ms: float, rate_hz: float, *, compensated: bool = False
) -> EnvelopeVerdict:
    """Whether a measured one-way delay is inside ``mode``'s safe envelope at ``rate_hz``."""
    mode = ControlMode.parse(mode) if isinstance(mode, str) else mode
    delay = _check_delay("one_way_delay_ms", one_way_delay_ms)
    bound = safe_delay_ms(mode, rate_hz, compensated=compensated)
    name = mode.value.upper() + (" (delay-aware)" if compensated and mode is ControlMode.IGBT else "")
    if delay <= bound:
        return EnvelopeVerdict(True, bound, f"{name} at {rate_hz:g} Hz: {delay:.0f} ms one-way is inside {bound:g} ms")
    if bound < 0:
        limit = "is not stable in contact at this rate even without delay"
    else:
        limit = f"is stable in contact up to {bound:g} ms one-way at this rate"
    advice = (
        "switch on the delay compensation or use SPBT"
        if mode is ControlMode.IGBT and not compensated
        else "use SPBT or IGBT with delay compensation"
        if mode is ControlMode.FRBT
        else "shorten the network path or raise the high-level rate"
    )
    return EnvelopeVerdict(
        False, bound, f"{name} {limit}; measured {delay:.0f} ms one-way: expect oscillation at contact, {advice}"
    )
