"""The paper's numerical simulation (Sec. IV-A, Table I, Fig. 4).

Two identical single-joint systems ``P = 1/(J s^2 + D s)``, each with an edge
controller ``C = Kd s + Kp`` at F2, coupled by a high level at F1 whose
commands are held by zero-order hold. At t = 0 a step torque ``f_l`` pushes the
leader; from ``contact_time_s`` the follower meets an environment of stiffness
``K_env`` at the position it had then.

Every (method, F1) run is one "joint" of a batch: the edge controllers and
plants are the vectorised models the Dynamixel emulator uses
(:mod:`agents.sim.edge`, :mod:`agents.sim.plant`), and the high level is the
product's own control law (:func:`server.control.laws.compute_commands`).
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import numpy as np

from agents.dynamixel.modes import mode_for
from agents.sim.edge import DerivativeOn, EdgeController, EdgeGains
from agents.sim.plant import LinkPlant
from server.control.laws import ArmReading, ControlMode, CouplingParams, compute_commands


class PaperSimParams(msgspec.Struct, frozen=True, kw_only=True):
    """Inputs of one papersim invocation; the defaults are the paper's Table I."""

    f1_hz: tuple[float, ...] = (1000.0, 100.0)
    """High-level rates F1, one panel each."""
    methods: tuple[ControlMode, ...] = (ControlMode.SPBT, ControlMode.FRBT, ControlMode.IGBT)
    force_n_m: float = 1.0e-2
    """Step torque f_l on the leader from t = 0."""
    kp: float = 10.0
    """P gain of both position controllers, N*m/rad."""
    kd: float = 2.0
    """D gain of both position controllers, N*m*s/rad."""
    inertia_kg_m2: float = 1.0e-3
    damping_n_m_s_per_rad: float = 1.0e-2
    k_env_n_m_per_rad: float = 1.0e4
    edge_hz: float = 1.0e4
    """Edge-controller (and plant integration) rate F2."""
    contact_time_s: float = 1.0
    duration_s: float = 2.0
    derivative_on: DerivativeOn = "measurement"
    """Discretisation of C: differentiate the error or only the measurement (see docs/paper-reproduction.md)."""
    derivative_filter_hz: float = 0.0
    """First-order low-pass on the derivative term; 0 = none."""
    delay_ticks: int = 0
    """Transport delay of the high level, in F1 ticks (0: applied at the tick it was sampled)."""
    divergence_bound_rad: float = 1.0e3

    def __post_init__(self) -> None:
        checks = {
            "edge_hz": self.edge_hz > 0,
            "kp": self.kp >= 0,
            "kd": self.kd >= 0,
            "duration_s": self.duration_s > 0,
            "inertia_kg_m2": self.inertia_kg_m2 > 0,
            "damping_n_m_s_per_rad": self.damping_n_m_s_per_rad >= 0,
            "k_env_n_m_per_rad": self.k_env_n_m_per_rad >= 0,
            "delay_ticks": self.delay_ticks >= 0,
            "contact_time_s": 0 < self.contact_time_s < self.duration_s,
            "f1_hz": len(self.f1_hz) > 0 and all(0 < f <= self.edge_hz for f in self.f1_hz),
            "methods": len(self.methods) > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(
                    f"papersim: invalid {name}={getattr(self, name)!r} "
                    "(need positive rates with every F1 <= edge rate, 0 < contact time < duration, "
                    "inertia > 0, gains, damping, stiffness and delay >= 0)"
                )


@dataclass(frozen=True)
class RunTrace:
    """Time histories of one (method, F1) run, sampled at the edge rate."""

    method: ControlMode
    f1_hz: float
    t_s: np.ndarray
    y_l_rad: np.ndarray
    y_f_rad: np.ndarray
    u_l: np.ndarray
    u_f: np.ndarray
    y_env_rad: float


def _tick_schedule(n_steps: int, edge_hz: float, f1_hz: float) -> np.ndarray:
    """Edge steps at which a high-level tick happens (t = j / F1, rounded to the edge grid)."""
    ticks = np.zeros(n_steps, dtype=bool)
    n_ticks = int(np.floor((n_steps - 1) * f1_hz / edge_hz)) + 1
    idx = np.round(np.arange(n_ticks) * edge_hz / f1_hz).astype(np.int64)
    ticks[idx[idx < n_steps]] = True
    return ticks


@np.errstate(invalid="ignore", over="ignore")  # a diverged run's NaNs are expected, not noise
def simulate(params: PaperSimParams) -> list[RunTrace]:
    """Run every (method, F1) pair of ``params`` and return their traces."""
    runs = [(m, f) for f in params.f1_hz for m in params.methods]
    n = len(runs)
    dt = 1.0 / params.edge_hz
    n_steps = round(params.duration_s * params.edge_hz) + 1
    contact_step = round(params.contact_time_s * params.edge_hz)

    gains = EdgeGains(
        kp_a_per_rad=params.kp,
        kd_a_s_per_rad=params.kd,
        derivative_on=params.derivative_on,
        derivative_filter_hz=params.derivative_filter_hz,
    )
    # Ideal current control with a unit torque constant: current == torque, no limit.
    leader_edge = EdgeController(n, gains, current_limit_a=np.inf)
    follower_edge = EdgeController(n, gains, current_limit_a=np.inf)
    leader = LinkPlant(n, params.inertia_kg_m2, params.damping_n_m_s_per_rad)
    follower = LinkPlant(n, params.inertia_kg_m2, params.damping_n_m_s_per_rad)

    schedule = np.stack([_tick_schedule(n_steps, params.edge_hz, f) for _, f in runs], axis=1)
    by_method = {m: np.array([i for i, (mm, _) in enumerate(runs) if mm is m]) for m in params.methods}
    pending: list[list[tuple]] = [[] for _ in range(n)]  # per run: goals waiting out the delay

    f_l = np.full(n, params.force_n_m)
    y_env = np.zeros(n)
    log = np.empty((4, n_steps, n))
    bound = params.divergence_bound_rad
    for k in range(n_steps):
        if k == contact_step:
            y_env = follower.q_rad.copy()
        ticking = schedule[k]
        if ticking.any():
            _high_level_tick(
                params.delay_ticks, ticking, by_method, leader, follower, leader_edge, follower_edge, pending
            )
        u_l = leader_edge.step(leader.q_rad, dt)
        u_f = follower_edge.step(follower.q_rad, dt)
        log[0, k], log[1, k], log[2, k], log[3, k] = leader.q_rad, follower.q_rad, u_l, u_f
        if k >= contact_step:
            penetration = follower.q_rad - y_env
            f_f: np.ndarray | float = np.where(penetration > 0.0, -params.k_env_n_m_per_rad * penetration, 0.0)
        else:
            f_f = 0.0
        leader.step(u_l + f_l, dt)
        follower.step(u_f + f_f, dt)
        # A run that left the sane bound is frozen at NaN; the others carry on.
        gone = ~((np.abs(follower.q_rad) < bound) & (np.abs(leader.q_rad) < bound))
        if gone.any():
            for plant in (leader, follower):
                plant.q_rad[gone] = np.nan
                plant.dq_rad_s[gone] = np.nan

    t = np.arange(n_steps) * dt
    return [
        RunTrace(
            m, f, t, log[0, :, i].copy(), log[1, :, i].copy(), log[2, :, i].copy(), log[3, :, i].copy(), float(y_env[i])
        )
        for i, (m, f) in enumerate(runs)
    ]


def _high_level_tick(delay_ticks, ticking, by_method, leader, follower, leader_edge, follower_edge, pending) -> None:
    """Sample both arms of the runs whose F1 tick is now; queue their goals, apply the due ones."""
    for method, idx in by_method.items():
        sel = idx[ticking[idx]]
        if sel.size == 0:
            continue
        # The follower's control input stands in for its measured current, as on hardware.
        lead = ArmReading(leader.q_rad[sel], leader.dq_rad_s[sel], leader_edge.u_a[sel])
        foll = ArmReading(follower.q_rad[sel], follower.dq_rad_s[sel], follower_edge.u_a[sel])
        l_cmd, f_cmd = compute_commands(method, lead, foll, CouplingParams.uniform(sel.size))
        for j, i in enumerate(sel):
            # the simulated servos realise the intents as the agent does (current-sensing motors)
            pending[i].append(
                (
                    mode_for(l_cmd.servo, True),
                    l_cmd.goal_position_rad[j],
                    l_cmd.goal_current_a[j],
                    mode_for(f_cmd.servo, True),
                    f_cmd.goal_position_rad[j],
                    f_cmd.goal_current_a[j],
                )
            )
            if len(pending[i]) > delay_ticks:
                lm, lp, lc, fm, fp, fc = pending[i].pop(0)
                leader_edge.set_goals(mode=int(lm), goal_position_rad=lp, goal_current_a=lc, index=i)
                follower_edge.set_goals(mode=int(fm), goal_position_rad=fp, goal_current_a=fc, index=i)
