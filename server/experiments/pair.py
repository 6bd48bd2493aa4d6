"""The paper's actuator-module experiment (Sec. IV-B, Fig. 5-6) through the whole stack.

Two emulated XM430-W350 with links (configs/xm430_pair.toml as the base rig,
the servos at their factory gains), the real router, coordinator and agents
over Zenoh (:mod:`server.experiments.harness`). Once the pair is engaged and
settled, a virtual operator pushes the leader's link with a constant torque
(t = 0); the follower's link meets the obstacle and stays pushed against it.
Both arms' states (over Zenoh, as the coordinator sees them) and the emulator's
ground truth are recorded; :mod:`server.experiments.metrics` turns them into
the figures.
"""

from __future__ import annotations

import logging
import math
import os
import re
import statistics
import time
from pathlib import Path

import msgspec
import numpy as np

from agents.config import RigConfig, load_rig, shipped_config
from agents.errors import ConfigError, IgbtError
from server.control.laws import ControlMode
from server.experiments.delay_link import DelayLink
from server.experiments.harness import EmulatorPlacement, RigHarness, loopback_endpoint
from server.experiments.metrics import PairMetrics, Stream, compute, finite_or_none, resample

logger = logging.getLogger(__name__)

MODES = ("spbt", "frbt", "igbt")
MAX_DELAY_MS = 500.0
"""Largest one-way delay the pair experiment accepts (the deadman and stale limits grow with it)."""
PROPOSED_DAMPING_N_M_S_PER_RAD = 0.12


class PairExperimentConfig(msgspec.Struct, frozen=True, kw_only=True):
    mode: str = "igbt"
    rate_hz: float = 1000.0
    """Both agents' loop rate; the coordinator computes on each new state."""
    torque_n_m: float = 0.15
    """The operator's constant torque on the leader's link from t = 0."""
    obstacle_rad: float | None = None
    """The follower's obstacle; None = the base config's."""
    damping_n_m_s_per_rad: float | None = PROPOSED_DAMPING_N_M_S_PER_RAD
    """Viscous friction of both links (replaces the base config's); None = the base config's.

    The shipped 0.02 leaves each servo's P-only loop (factory D gain 0) with a damping
    ratio of about 0.1, and the coupled pair rings at 30-40 Hz through the loop's
    delay in every law; 0.12 (about a seventh of the motor's back-EMF damping when
    voltage-driven) is the proposed value (docs/experiment-pair.md)."""
    duration_s: float = 6.0
    """Recorded time after the push."""
    lead_in_s: float = 0.5
    """Recorded time before the push (the pair at rest, engaged)."""
    base_config: str = ""
    """Base rig TOML; empty = the shipped configs/xm430_pair.toml."""
    emulators: EmulatorPlacement = "threads"
    contact_tolerance_rad: float = 0.005
    start_attempts: int = 3
    """Start-ups to try: on a loaded machine a bus can time out while everything starts."""
    delay_ms: float = 0.0
    """One-way delay between the leader's site (router, coordinator, leader) and the follower, both
    directions (``--delay-ms``): the follower agent talks to the router through a
    :class:`~server.experiments.delay_link.DelayLink`."""
    delay_lf_ms: float | None = None
    """Leader to follower (the follower's commands); None = ``delay_ms``."""
    delay_fl_ms: float | None = None
    """Follower to leader (the follower's states); None = ``delay_ms``."""
    delay_compensation: str = "auto"
    """``coordinator.delay_compensation`` of the run (``--delay-compensation``): "auto" shapes an
    IGBT leader's gate with the measured delay (server/link_monitor.py), "off" keeps plain IGBT."""
    json_path: str | None = None
    plot_path: str | None = None
    quiet: bool = False

    @property
    def one_way_delays_ms(self) -> tuple[float, float]:
        """``(leader to follower, follower to leader)`` in ms."""
        lf = self.delay_ms if self.delay_lf_ms is None else self.delay_lf_ms
        fl = self.delay_ms if self.delay_fl_ms is None else self.delay_fl_ms
        return lf, fl

    def __post_init__(self) -> None:
        for flag, v in (
            ("--delay-ms", self.delay_ms),
            ("--delay-lf-ms", self.delay_lf_ms),
            ("--delay-fl-ms", self.delay_fl_ms),
        ):
            if v is not None and not (math.isfinite(v) and 0.0 <= v <= MAX_DELAY_MS):
                raise ConfigError(f"{flag} {v:g} is not a one-way delay; give 0..{MAX_DELAY_MS:g} ms, e.g. {flag} 20")
        if self.mode not in MODES:
            raise ConfigError(f"--mode {self.mode!r} is not valid; use one of {', '.join(MODES)}")
        if not 1.0 <= self.rate_hz <= 2000.0:
            raise ConfigError(f"--rate {self.rate_hz:g} is outside 1..2000 Hz (the paper uses 1000 and 100)")
        if not (math.isfinite(self.torque_n_m) and self.torque_n_m > 0):
            raise ConfigError(f"--torque {self.torque_n_m} must be a positive torque in N*m, e.g. 0.15")
        d = self.damping_n_m_s_per_rad
        if d is not None and not (math.isfinite(d) and d >= 0):
            raise ConfigError(f"--damping {d} must be a viscous friction >= 0 in N*m*s/rad, e.g. 0.12")
        if not 0.5 <= self.duration_s <= 120.0:
            raise ConfigError(f"--duration {self.duration_s:g} must be within 0.5..120 s")


class Series(msgspec.Struct, frozen=True):
    """Both arms on one time grid (the agents' states over Zenoh, interpolated)."""

    t_s: list[float]
    q_leader_rad: list[float]
    q_follower_rad: list[float]
    i_leader_a: list[float]
    i_follower_a: list[float]
    held: list[int] = msgspec.field(default_factory=list)
    """1 where either agent held at that time (its latest state before it said so), else 0."""


class WorldSeries(msgspec.Struct, frozen=True):
    """The emulators' ground truth (``sim/world``), on the follower's world samples."""

    t_s: list[float]
    q_leader_rad: list[float]
    q_follower_rad: list[float]


class PairResult(msgspec.Struct, frozen=True, kw_only=True):
    mode: str
    target_rate_hz: float
    time_to_contact_s: float | None
    penetration_rad: float | None
    contact_current_std_a: float | None
    action_reaction_residual: float | None
    rate_hz: float | None
    """The lower of the two agents' median achieved loop rates after the push."""
    rate_hz_by_arm: dict[str, float]
    contact_position_std_rad: float | None
    free_speed_rad_s: float | None
    leader_overshoot_rad: float | None
    settled_window_s: list[float | None]
    torque_n_m: float
    obstacle_rad: float
    damping_n_m_s_per_rad: float
    """The links' viscous friction in this run."""
    duration_s: float
    leader_latency_ms_p50: float | None
    """Follower bus read to leader bus write (the agents' own measure)."""
    leader_latency_ms_p99: float | None
    holding_fraction: float
    """Fraction of state samples after the push in which either arm held (deadman, stale, switching)."""
    hold_reasons: dict[str, int]
    """Why the agents held after the push (numbers replaced by N) -> number of state samples."""
    load_1min: float | None = None
    """The machine's 1-minute load average when the run started (it shares the cores)."""
    delay_lf_ms: float = 0.0
    """One-way delay leader to follower of this run (``--delay-ms``)."""
    delay_fl_ms: float = 0.0
    """One-way delay follower to leader of this run."""
    samples: dict[str, int]
    definitions: str
    series: Series
    world: WorldSeries


# -- the rig -----------------------------------------------------------------------------------------
def derive_rig(base: RigConfig, cfg: PairExperimentConfig) -> RigConfig:
    """The run's rig: ``base`` with the agents' rate, the mode, the obstacle, the links' damping,
    and the coordinator computing on every new state."""
    pair = base.pairs[0]
    arms = {}
    for name, arm in base.arms.items():
        arm = msgspec.structs.replace(arm, rate_hz=cfg.rate_hz)
        world = arm.sim.single_link
        if name == pair.follower and cfg.obstacle_rad is not None:
            world = msgspec.structs.replace(world, obstacle_rad=cfg.obstacle_rad)
        if cfg.damping_n_m_s_per_rad is not None:
            world = msgspec.structs.replace(
                world, friction=msgspec.structs.replace(world.friction, viscous_n_m_s_per_rad=cfg.damping_n_m_s_per_rad)
            )
        arm = msgspec.structs.replace(arm, sim=msgspec.structs.replace(arm.sim, single_link=world))
        arms[name] = arm
    if arms[pair.follower].sim.single_link.obstacle_rad is None:
        raise ConfigError(f"{base.path}: the follower {pair.follower!r} has no obstacle; pass --obstacle RAD")
    coordinator = msgspec.structs.replace(
        base.coordinator, mode=cfg.mode, rate_hz=None, delay_compensation=cfg.delay_compensation
    )
    round_trip_ms = sum(cfg.one_way_delays_ms)
    if round_trip_ms > 0:
        # A command is as old as the state it was made of: the deadman and the stale limit must
        # allow the network's delay on top of what they allow on one host.
        arms = {
            name: msgspec.structs.replace(arm, deadman_ms=min(5000.0, arm.deadman_ms + round_trip_ms))
            for name, arm in arms.items()
        }
        coordinator = msgspec.structs.replace(coordinator, stale_ms=min(5000.0, coordinator.stale_ms + round_trip_ms))
    return msgspec.structs.replace(base, arms=arms, coordinator=coordinator)


def _base(cfg: PairExperimentConfig) -> RigConfig:
    return load_rig(cfg.base_config or shipped_config("xm430_pair"))


# -- the run --------------------------------------------------------------------------------------------
def _started(
    rig: RigConfig, cfg: PairExperimentConfig, endpoint: str, agent_endpoints: dict[str, str] | None = None
) -> RigHarness:
    for attempt in range(1, cfg.start_attempts + 1):
        try:
            return RigHarness(
                rig,
                mode=cfg.mode,
                emulators=cfg.emulators,
                endpoint=endpoint,
                agent_endpoints=agent_endpoints,
            ).start()
        except IgbtError as exc:
            if attempt == cfg.start_attempts:
                raise
            logger.warning("start-up %d failed, retrying: %s", attempt, str(exc)[:300])
    raise AssertionError("unreachable")


def run_pair(cfg: PairExperimentConfig) -> PairResult:
    """Start the rig, push, record, stop; the result with metrics and series."""
    rig = derive_rig(_base(cfg), cfg)
    pair = rig.pairs[0]
    lead, foll = pair.leader, pair.follower
    n = rig.arm(lead).n_joints
    obstacle = rig.arm(foll).sim.single_link.obstacle_rad
    if obstacle is None:  # not reached: derive_rig refuses a follower without one
        raise ConfigError(f"the follower {foll!r} has no obstacle")
    damping = rig.arm(foll).sim.single_link.friction.viscous_n_m_s_per_rad
    load = os.getloadavg()[0]
    lf_ms, fl_ms = cfg.one_way_delays_ms
    link: DelayLink | None = None
    endpoint = loopback_endpoint()
    if lf_ms > 0 or fl_ms > 0:
        port = int(endpoint.rsplit(":", 1)[1])
        link = DelayLink(("127.0.0.1", port), up_ms=fl_ms, down_ms=lf_ms).start()
    try:
        with _started(rig, cfg, endpoint, {foll: link.endpoint} if link else None) as h:
            states, worlds, push_ns = _record(h, cfg, lead, foll, n)
    finally:
        if link is not None:
            link.stop()
    result = build_result(cfg, obstacle, damping, push_ns, states[lead], states[foll], worlds[lead], worlds[foll])
    return msgspec.structs.replace(result, load_1min=load, delay_lf_ms=lf_ms, delay_fl_ms=fl_ms)


def _record(h: RigHarness, cfg: PairExperimentConfig, lead: str, foll: str, n: int):
    """Engage, push, record; the states and world samples of both arms and the push time."""
    rec = h.recorder
    want = ControlMode.parse(cfg.mode).leader_servo
    h.wait(
        lambda: (
            lead in rec.latest_state
            and foll in rec.latest_state
            and all(kind == want for kind in rec.latest_state[lead].servo)
            and not rec.latest_state[foll].holding
            and not rec.latest_state[lead].holding
        ),
        15.0,
        f"the leader a {want} servo and both arms engaged",
    )
    time.sleep(0.3)  # settle after the mode switch
    rec.start_recording()
    time.sleep(cfg.lead_in_s)
    push_ns = rec.push(lead, [cfg.torque_n_m] + [0.0] * (n - 1))
    end = time.monotonic() + cfg.duration_s
    while time.monotonic() < end:
        h.check_alive()
        time.sleep(0.05)
    rec.stop_recording()
    rec.push(lead, [0.0] * n)
    states = {a: list(rec.states[a]) for a in (lead, foll)}
    worlds = {a: list(rec.worlds[a]) for a in (lead, foll)}
    return states, worlds, push_ns


def _stream(states, push_ns: int) -> Stream:
    return Stream(
        np.array([(s.stamp_ns - push_ns) / 1e9 for s in states]),
        np.array([s.q_rad[0] for s in states]),
        np.array([s.current_a[0] for s in states]),
    )


def _round(a: np.ndarray, digits: int) -> list[float]:
    return [round(float(x), digits) for x in a]


def build_result(
    cfg: PairExperimentConfig,
    obstacle_rad: float,
    damping: float | list[float],
    push_ns: int,
    leader_states,
    follower_states,
    leader_worlds,
    follower_worlds,
) -> PairResult:
    """Metrics and series from what the recorder received (see :mod:`server.experiments.metrics`)."""
    if len(leader_states) < 2 or len(follower_states) < 2:
        raise ConfigError(
            f"the run recorded {len(leader_states)} leader and {len(follower_states)} follower "
            "states; the agents did not publish (see their output)"
        )
    sl, sf = _stream(leader_states, push_ns), _stream(follower_states, push_ns)
    tw = np.array([(w.stamp_ns - push_ns) / 1e9 for w in follower_worlds])
    qw_f = np.array([w.q_rad[0] for w in follower_worlds])
    tw_l = np.array([(w.stamp_ns - push_ns) / 1e9 for w in leader_worlds])
    qw_l = np.interp(tw, tw_l, [w.q_rad[0] for w in leader_worlds]) if len(leader_worlds) else np.full_like(tw, np.nan)
    f_held = np.array([s.holding for s in follower_states], dtype=bool)
    l_flags = np.array([s.holding for s in leader_states], dtype=bool)
    at = np.clip(np.searchsorted(sl.t_s, sf.t_s, side="right") - 1, 0, len(l_flags) - 1)
    m: PairMetrics = compute(
        sl,
        sf,
        obstacle_rad,
        tolerance_rad=cfg.contact_tolerance_rad,
        world_follower_q=(tw, qw_f) if tw.size else None,
        held=f_held | l_flags[at],
    )
    dt = 1.0 / min(cfg.rate_hz, 1000.0)
    grid = np.arange(-cfg.lead_in_s, cfg.duration_s + 1e-9, dt)
    grid = grid[(grid >= max(sl.t_s[0], sf.t_s[0])) & (grid <= min(sl.t_s[-1], sf.t_s[-1]))]
    ql, il = resample(sl, grid)
    qf, i_f = resample(sf, grid)
    held_grid = np.zeros(grid.shape, dtype=int)
    for states, stream in ((leader_states, sl), (follower_states, sf)):
        flags = np.array([s.holding for s in states], dtype=int)
        idx = np.clip(np.searchsorted(stream.t_s, grid, side="right") - 1, 0, len(flags) - 1)
        held_grid |= flags[idx]
    after = {
        a: [s for s in st if s.stamp_ns >= push_ns]
        for a, st in (("leader", leader_states), ("follower", follower_states))
    }
    rates = {a: statistics.median(s.tick_rate_hz for s in st) for a, st in after.items() if st}
    lat = np.array([s.latency_ns / 1e6 for s in after["leader"] if s.latency_ns > 0])
    all_after = after["leader"] + after["follower"]
    held = [s for s in all_after if s.holding]
    f = finite_or_none
    return PairResult(
        mode=cfg.mode,
        target_rate_hz=cfg.rate_hz,
        time_to_contact_s=f(m.time_to_contact_s),
        penetration_rad=f(m.penetration_rad),
        contact_current_std_a=f(m.contact_current_std_a),
        action_reaction_residual=f(m.action_reaction_residual),
        rate_hz=f(min(rates.values())) if len(rates) == 2 else None,
        rate_hz_by_arm=rates,
        contact_position_std_rad=f(m.contact_position_std_rad),
        free_speed_rad_s=f(m.free_speed_rad_s),
        leader_overshoot_rad=f(m.leader_overshoot_rad),
        settled_window_s=[f(x) for x in m.settled_window_s],
        torque_n_m=cfg.torque_n_m,
        obstacle_rad=obstacle_rad,
        damping_n_m_s_per_rad=float(np.atleast_1d(damping)[0]),
        duration_s=cfg.duration_s,
        leader_latency_ms_p50=f(float(np.percentile(lat, 50))) if lat.size else None,
        leader_latency_ms_p99=f(float(np.percentile(lat, 99))) if lat.size else None,
        holding_fraction=len(held) / len(all_after) if all_after else 1.0,
        hold_reasons=_reasons(held),
        samples={
            "leader_states": len(leader_states),
            "follower_states": len(follower_states),
            "world_samples": len(follower_worlds),
        },
        definitions=DEFINITIONS,
        series=Series(_round(grid, 4), _round(ql, 5), _round(qf, 5), _round(il, 5), _round(i_f, 5), held_grid.tolist()),
        world=WorldSeries(_round(tw, 4), _round(qw_l, 5), _round(qw_f, 5)),
    )


def _reasons(held) -> dict[str, int]:
    out: dict[str, int] = {}
    for s in held:
        key = re.sub(r"\d+(\.\d+)?", "N", s.hold_reason.split(";")[0]) or "holding"
        out[key] = out.get(key, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


DEFINITIONS = (
    "t = 0 at the operator's push; time_to_contact_s: first follower sample within "
    "contact_tolerance of the obstacle; penetration_rad: largest follower angle past the obstacle "
    "(encoder and ground truth); settled contact window: last half of [contact, end], without the "
    "samples in which an agent held; "
    "contact_current_std_a: follower current std in that window; action_reaction_residual: "
    "mean|i_l + i_f| / mean|i_f| in that window; rate_hz: lower of the agents' median achieved "
    "loop rates after the push"
)


def write_json(result: PairResult, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(msgspec.json.encode(result) + b"\n")
    return path


def summary_line(r: PairResult) -> str:
    def g(x, scale=1.0, fmt=".3f", unit=""):
        return "n/a" if x is None else f"{x * scale:{fmt}}{unit}"

    return (
        f"{r.mode.upper()} at {r.target_rate_hz:g} Hz (achieved {g(r.rate_hz, fmt='.0f', unit=' Hz')}, "
        f"damping {r.damping_n_m_s_per_rad:g} N*m*s/rad"
        + (f", delay {r.delay_lf_ms:g}/{r.delay_fl_ms:g} ms" if r.delay_lf_ms or r.delay_fl_ms else "")
        + "): "
        f"contact after {g(r.time_to_contact_s, unit=' s')}, penetration {g(r.penetration_rad, 1e3, '.1f', ' mrad')}, "
        f"contact current std {g(r.contact_current_std_a, 1e3, '.1f', ' mA')}, "
        f"action-reaction residual {g(r.action_reaction_residual, fmt='.2f')}, "
        f"held {100 * r.holding_fraction:.1f} % of samples"
    )
