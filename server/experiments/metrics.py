"""Metrics of the actuator-module experiment, from recorded series (pure numpy, no I/O).

Time is measured from the operator's push (t = 0). Definitions (also in docs/experiment-pair.md):

- ``time_to_contact_s``: first follower sample at or past ``obstacle - tolerance``
  (the tolerance covers the encoder's 1.5 mrad resolution and the penalty
  contact's sub-millirad static penetration).
- ``penetration_rad``: largest follower angle past the obstacle after the push,
  over the agent's encoder samples and the emulator's ground truth (0 if it
  never passed it).
- contact phase: from ``time_to_contact_s`` to the end of the run, the operator
  still pushing. The *settled contact window* is its last half.
- ``contact_current_std_a``: standard deviation of the follower's current in the
  settled contact window (samples in which an agent held are left out: the law
  was not in control then; the run reports how many there were).
- ``action_reaction_residual``: ``mean |i_l + i_f| / mean |i_f|`` in the settled
  contact window (0 = a perfect action-reaction pair).
- ``contact_position_std_rad``: the follower's position spread in that window.
- ``free_speed_rad_s``: mean follower speed from the push to the contact.
- ``leader_overshoot_rad``: the leader's largest angle past the obstacle in the
  first ``OVERSHOOT_WINDOW_S`` (0.5 s) of contact.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np


class Stream(msgspec.Struct, frozen=True):
    """One arm's samples: time from the push [s], position [rad], current [A]."""

    t_s: np.ndarray
    q_rad: np.ndarray
    current_a: np.ndarray


class PairMetrics(msgspec.Struct, frozen=True, kw_only=True):
    time_to_contact_s: float
    penetration_rad: float
    contact_current_std_a: float
    action_reaction_residual: float
    contact_position_std_rad: float
    free_speed_rad_s: float
    leader_overshoot_rad: float
    """Largest leader angle past the obstacle within ``OVERSHOOT_WINDOW_S`` of the contact (the
    overshoot at the moment of contact; how far the operator's hand got before it was stopped)."""
    settled_window_s: tuple[float, float]
    """The settled contact window [start, end] from the push; NaN if there was no contact."""


NAN = float("nan")
OVERSHOOT_WINDOW_S = 0.5


def resample(stream: Stream, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and current of ``stream`` at times ``t_s`` (linear interpolation, held at the ends)."""
    return np.interp(t_s, stream.t_s, stream.q_rad), np.interp(t_s, stream.t_s, stream.current_a)


def compute(
    leader: Stream,
    follower: Stream,
    obstacle_rad: float,
    *,
    tolerance_rad: float = 0.005,
    world_follower_q: tuple[np.ndarray, np.ndarray] | None = None,
    q0_rad: float = 0.0,
    held: np.ndarray | None = None,
) -> PairMetrics:
    """The metrics of one run (see the module docstring); NaN where there was no contact.

    ``world_follower_q`` is the ground truth ``(t_s, q_rad)`` of the follower, used
    for the penetration only. ``held`` (per follower sample: an agent held then) takes
    those samples out of the settled contact window: the law was not in control.
    """
    after = follower.t_s >= 0.0
    tf, qf, i_f = follower.t_s[after], follower.q_rad[after], follower.current_a[after]
    hit = np.flatnonzero(qf >= obstacle_rad - tolerance_rad)
    peaks = [float(np.max(qf))] if qf.size else []
    if world_follower_q is not None:
        tw, qw = world_follower_q
        if np.any(tw >= 0.0):
            peaks.append(float(np.max(qw[tw >= 0.0])))
    penetration = max(0.0, max(peaks) - obstacle_rad) if peaks else NAN
    if hit.size == 0:
        overshoot = NAN
        return PairMetrics(
            time_to_contact_s=NAN,
            penetration_rad=penetration,
            contact_current_std_a=NAN,
            action_reaction_residual=NAN,
            contact_position_std_rad=NAN,
            free_speed_rad_s=NAN,
            leader_overshoot_rad=overshoot,
            settled_window_s=(NAN, NAN),
        )
    t_contact = float(tf[hit[0]])
    la = (leader.t_s >= t_contact) & (leader.t_s <= t_contact + OVERSHOOT_WINDOW_S)
    overshoot = max(0.0, float(np.max(leader.q_rad[la])) - obstacle_rad) if np.any(la) else NAN
    t_end = float(tf[-1])
    w0 = t_contact + 0.5 * (t_end - t_contact)
    win = (tf >= w0) & (tf <= t_end)
    if held is not None:
        win &= ~np.asarray(held, dtype=bool)[after]
    i_win = i_f[win]
    _, i_l_at_f = resample(leader, tf[win])
    mean_if = float(np.mean(np.abs(i_win))) if i_win.size else NAN
    residual = float(np.mean(np.abs(i_l_at_f + i_win))) / mean_if if mean_if and mean_if > 0 else NAN
    return PairMetrics(
        time_to_contact_s=t_contact,
        penetration_rad=penetration,
        contact_current_std_a=float(np.std(i_win)) if i_win.size > 1 else NAN,
        action_reaction_residual=residual,
        contact_position_std_rad=float(np.std(qf[win])) if i_win.size > 1 else NAN,
        free_speed_rad_s=(obstacle_rad - tolerance_rad - q0_rad) / t_contact if t_contact > 0 else NAN,
        leader_overshoot_rad=overshoot,
        settled_window_s=(w0, t_end),
    )


def finite_or_none(x: float) -> float | None:
    """JSON has no NaN: non-finite metrics are written as null."""
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None
