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

import math
from dataclasses import dataclass

import msgspec
import numpy as np

from agents.dynamixel.modes import mode_for
from agents.sim.edge import DerivativeOn, EdgeController, EdgeGains
from agents.sim.plant import LinkPlant
from server.control.delay_shaping import LeaderShaping, shape_gate, stack_shaping
from server.control.laws import ArmIntent, ArmReading, ControlMode, CouplingParams, compute_commands

MAX_DELAY_MS = 1000.0
"""Largest one-way delay papersim accepts: beyond a second nothing here is teleoperation."""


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
    """Transport delay of the high level, in F1 ticks (0: applied at the tick it was sampled); adds to
    both one-way delays below."""
    delay_ms: float = 0.0
    """One-way network delay between the arms, both directions (``--delay-ms``)."""
    delay_lf_ms: float | None = None
    """Leader to follower (the follower's command, made of the leader's state); None = ``delay_ms``."""
    delay_fl_ms: float | None = None
    """Follower to leader (the follower's state, that the leader's command is made of); None = ``delay_ms``."""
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
        for name, flag in (
            ("delay_ms", "--delay-ms"),
            ("delay_lf_ms", "--delay-lf-ms"),
            ("delay_fl_ms", "--delay-fl-ms"),
        ):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and 0.0 <= value <= MAX_DELAY_MS):
                raise ValueError(
                    f"papersim: {flag} {value!r} is not a one-way delay; give 0..{MAX_DELAY_MS:g} ms "
                    "(e.g. --delay-ms 20)"
                )
        for name, ok in checks.items():
            if not ok:
                raise ValueError(
                    f"papersim: invalid {name}={getattr(self, name)!r} "
                    "(need positive rates with every F1 <= edge rate, 0 < contact time < duration, "
                    "inertia > 0, gains, damping, stiffness and delay >= 0)"
                )

    @property
    def one_way_delays_ms(self) -> tuple[float, float]:
        """``(leader to follower, follower to leader)`` network delays in ms (without ``delay_ticks``)."""
        lf = self.delay_ms if self.delay_lf_ms is None else self.delay_lf_ms
        fl = self.delay_ms if self.delay_fl_ms is None else self.delay_fl_ms
        return lf, fl


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch: a law at a high-level rate behind a one-way delay in each direction."""

    method: ControlMode
    f1_hz: float
    delay_lf_ms: float = 0.0
    delay_fl_ms: float = 0.0
    shaping: LeaderShaping | None = None
    """Delay-aware IGBT (:mod:`server.control.delay_shaping`): the shaping of the leader's command;
    None = the plain law."""

    @property
    def label(self) -> str:
        return f"{self.method.value}-da" if self.shaping is not None else self.method.value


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
    spec: RunSpec | None = None
    """The run's delays and shaping (None: a run of :func:`simulate` without them)."""


def _tick_schedule(n_steps: int, edge_hz: float, f1_hz: float) -> np.ndarray:
    """Edge steps at which a high-level tick happens (t = j / F1, rounded to the edge grid)."""
    ticks = np.zeros(n_steps, dtype=bool)
    n_ticks = int(np.floor((n_steps - 1) * f1_hz / edge_hz)) + 1
    idx = np.round(np.arange(n_ticks) * edge_hz / f1_hz).astype(np.int64)
    ticks[idx[idx < n_steps]] = True
    return ticks


class DelayLine:
    """A per-run delay line on the edge grid: what is written at step ``k`` is read at ``k + delay``.

    One slot per edge step (a ring of ``max(delay) + 1``), so a delay is exact to the edge period
    (0.1 ms at Table I's 10 kHz); a run's delay is its own. Before anything was written a read
    gives ``initial``.
    """

    def __init__(self, delay_steps: np.ndarray, width: int, initial: np.ndarray | None = None) -> None:
        self.delay = np.asarray(delay_steps, dtype=np.int64)
        if self.delay.ndim != 1 or np.any(self.delay < 0):
            raise ValueError(f"delay_steps must be one non-negative integer per run, got {delay_steps!r}")
        self.n = self.delay.size
        self.size = int(self.delay.max(initial=0)) + 1
        self.buf = np.zeros((self.size, width, self.n))
        if initial is not None:
            self.buf[:] = np.asarray(initial, dtype=np.float64).reshape(1, width, self.n)
        self._cols = np.arange(self.n)

    def write(self, k: int, value: np.ndarray) -> None:
        """Store ``value`` (``width`` x runs) as the sample of step ``k``."""
        self.buf[k % self.size] = value

    def read(self, k: int) -> np.ndarray:
        """Each run's sample of step ``k - delay`` (``width`` x runs)."""
        return self.buf[(k - self.delay) % self.size, :, self._cols].T


def delay_steps(delay_ms: float, edge_hz: float) -> int:
    """A one-way delay in edge steps (exact when the delay is a multiple of the edge period)."""
    return round(delay_ms * 1e-3 * edge_hz)


def simulate(params: PaperSimParams) -> list[RunTrace]:
    """Run every (method, F1) pair of ``params`` (at its one-way delays) and return their traces."""
    lf, fl = params.one_way_delays_ms
    specs = [RunSpec(m, f, lf, fl) for f in params.f1_hz for m in params.methods]
    return simulate_runs(params, specs)


@np.errstate(invalid="ignore", over="ignore")  # a diverged run's NaNs are expected, not noise
def simulate_runs(params: PaperSimParams, specs: list[RunSpec]) -> list[RunTrace]:
    """Run ``specs`` as one vectorised batch on ``params``' plant, gains and scenario.

    The high level of each run ticks at its F1. At a tick each arm's state is sampled (the agent
    publishes it); the follower's sample reaches the leader's side ``delay_fl`` later and the
    leader's sample the follower's side ``delay_lf`` later (plus ``delay_ticks`` F1 ticks both
    ways), on the edge grid. On arrival the law is computed from the arrived sample and the
    receiving arm's latest own sample, and the receiving servo takes the new goals at once (the
    coordinator computes on every new state). With no delay this is the paper's sampled loop.
    """
    n = len(specs)
    if n == 0:
        raise ValueError("papersim: no runs to simulate")
    for sp in specs:
        if not 0 < sp.f1_hz <= params.edge_hz:
            raise ValueError(f"papersim: F1 {sp.f1_hz:g} Hz must be within 0..{params.edge_hz:g} Hz (the edge rate)")
        for name in ("delay_lf_ms", "delay_fl_ms"):
            v = getattr(sp, name)
            if not (math.isfinite(v) and 0.0 <= v <= MAX_DELAY_MS):
                raise ValueError(f"papersim: {name} {v!r} must be within 0..{MAX_DELAY_MS:g} ms")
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

    schedule = np.stack([_tick_schedule(n_steps, params.edge_hz, sp.f1_hz) for sp in specs], axis=1)
    tick_steps = np.array([round(params.delay_ticks * params.edge_hz / sp.f1_hz) for sp in specs], dtype=np.int64)
    d_lf = np.array([delay_steps(sp.delay_lf_ms, params.edge_hz) for sp in specs], dtype=np.int64) + tick_steps
    d_fl = np.array([delay_steps(sp.delay_fl_ms, params.edge_hz) for sp in specs], dtype=np.int64) + tick_steps
    # Samples (q, dq, u) in flight: the leader's toward the follower, the follower's toward the leader.
    to_follower, to_leader = DelayLine(d_lf, 3), DelayLine(d_fl, 3)
    leader_sample, follower_sample = np.zeros((3, n)), np.zeros((3, n))  # each arm's latest own sample
    groups = _groups(specs)
    gate_memory = np.zeros(n)  # delay-aware IGBT: each run's shaped gate (the filter's state; the gate starts at 0)
    runs = np.arange(n)

    f_l = np.full(n, params.force_n_m)
    y_env = np.zeros(n)
    log = np.empty((4, n_steps, n))
    bound = params.divergence_bound_rad
    for k in range(n_steps):
        if k == contact_step:
            y_env = follower.q_rad.copy()
        ticking = schedule[k]
        if ticking.any():
            # The follower's control input stands in for its measured current, as on hardware.
            leader_sample[:, ticking] = np.stack((leader.q_rad, leader.dq_rad_s, leader_edge.u_a))[:, ticking]
            follower_sample[:, ticking] = np.stack((follower.q_rad, follower.dq_rad_s, follower_edge.u_a))[:, ticking]
        to_follower.write(k, leader_sample)
        to_leader.write(k, follower_sample)
        # a sample sent at a tick arrives exactly its delay later
        at_follower = (k >= d_lf) & schedule[np.maximum(k - d_lf, 0), runs]
        at_leader = (k >= d_fl) & schedule[np.maximum(k - d_fl, 0), runs]
        if at_leader.any():
            _apply_leader(groups, at_leader, leader_sample, to_leader.read(k), leader_edge, gate_memory)
        if at_follower.any():
            _apply_follower(groups, at_follower, to_follower.read(k), follower_sample, follower_edge)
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
            sp.method,
            sp.f1_hz,
            t,
            log[0, :, i].copy(),
            log[1, :, i].copy(),
            log[2, :, i].copy(),
            log[3, :, i].copy(),
            float(y_env[i]),
            sp,
        )
        for i, sp in enumerate(specs)
    ]


def _groups(specs: list[RunSpec]) -> list[tuple[ControlMode, np.ndarray, LeaderShaping | None]]:
    """Runs that one vectorised call of the law serves: (method, run indices, stacked shaping or None)."""
    out = []
    for method in dict.fromkeys(sp.method for sp in specs):
        for shaped in (False, True):
            idx = np.array(
                [i for i, sp in enumerate(specs) if sp.method is method and (sp.shaping is not None) == shaped],
                dtype=np.int64,
            )
            if idx.size == 0:
                continue
            shapings = [sh for i in idx if (sh := specs[i].shaping) is not None]
            shaping = stack_shaping(shapings) if shaped else None
            out.append((method, idx, shaping))
    return out


def _reading(sample: np.ndarray, sel: np.ndarray) -> ArmReading:
    return ArmReading(sample[0, sel], sample[1, sel], sample[2, sel])


def _apply_leader(groups, arrived, leader_sample, follower_arrived, leader_edge, gate_memory) -> None:
    """New leader goals for the runs whose follower sample arrived now (with the leader's latest own)."""
    for method, idx, shaping in groups:
        mask = arrived[idx]
        if not mask.any():
            continue
        sel = idx[mask]
        lead, foll = _reading(leader_sample, sel), _reading(follower_arrived, sel)
        l_cmd, _ = compute_commands(method, lead, foll, CouplingParams.uniform(sel.size))
        if shaping is not None:
            gate = shape_gate(l_cmd.goal_current_a, shaping.select(mask), gate_memory[sel])
            gate_memory[sel] = gate
            l_cmd = ArmIntent(l_cmd.servo, l_cmd.goal_position_rad, gate)
        # the simulated servos realise the intents as the agent does (current-sensing motors)
        leader_edge.set_goals(
            mode=int(mode_for(l_cmd.servo, True)),
            goal_position_rad=l_cmd.goal_position_rad,
            goal_current_a=l_cmd.goal_current_a,
            index=sel,
        )


def _apply_follower(groups, arrived, leader_arrived, follower_sample, follower_edge) -> None:
    """New follower goals for the runs whose leader sample arrived now."""
    for method, idx, _ in groups:
        mask = arrived[idx]
        if not mask.any():
            continue
        sel = idx[mask]
        _, f_cmd = compute_commands(
            method, _reading(leader_arrived, sel), _reading(follower_sample, sel), CouplingParams.uniform(sel.size)
        )
        follower_edge.set_goals(
            mode=int(mode_for(f_cmd.servo, True)),
            goal_position_rad=f_cmd.goal_position_rad,
            goal_current_a=f_cmd.goal_current_a,
            index=sel,
        )


MAP_LAWS = ("spbt", "frbt", "igbt", "igbt-da")
"""The stability map's rows (server/papersim/stability.py): the paper's three laws and the delay-aware IGBT."""
