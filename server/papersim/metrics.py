"""Figures of merit of one papersim run, as the issue and docs define them."""

from __future__ import annotations

import msgspec
import numpy as np

from server.papersim.sim import RunTrace


class RunMetrics(msgspec.Struct, frozen=True):
    method: str
    f1_hz: float
    free_speed_rad_s: float
    """y_f at the contact time divided by the contact time."""
    contact_error_rad: float
    """Mean of y_l - y_f over the last 10 % of the run."""
    rebound_rad: float
    """Largest drop of y_f below its value at the contact time, after contact."""
    penetration_rad: float
    """Largest y_f - y_env after contact."""
    diverged: bool
    """True if any state left the sane bound (or became non-finite)."""
    free_motion_lag_rad: float
    """y_l - y_f just before contact: how far the follower trails in free motion."""


def compute_metrics(trace: RunTrace, contact_time_s: float, bound_rad: float = 1.0e3) -> RunMetrics:
    t, y_l, y_f = trace.t_s, trace.y_l_rad, trace.y_f_rad
    diverged = bool(
        not (np.all(np.isfinite(y_l)) and np.all(np.isfinite(y_f)))
        or np.max(np.abs(y_l)) >= bound_rad
        or np.max(np.abs(y_f)) >= bound_rad
    )
    k_c = int(np.searchsorted(t, contact_time_s - 1e-12))
    tail = t >= t[-1] - 0.1 * (t[-1] - t[0])
    after = y_f[k_c:]
    y_at_contact = float(y_f[k_c])
    if diverged:
        nan = float("nan")
        return RunMetrics(trace.method.value, trace.f1_hz, y_at_contact / contact_time_s, nan, nan, nan, True, nan)
    return RunMetrics(
        method=trace.method.value,
        f1_hz=trace.f1_hz,
        free_speed_rad_s=y_at_contact / contact_time_s,
        contact_error_rad=float(np.mean(y_l[tail] - y_f[tail])),
        rebound_rad=float(max(0.0, y_at_contact - np.min(after))),
        penetration_rad=float(max(0.0, np.max(after - trace.y_env_rad))),
        diverged=False,
        free_motion_lag_rad=float(y_l[k_c] - y_at_contact),
    )
