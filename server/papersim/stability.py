"""The stability map (issue 16 part 4): each law x one-way delay x high-level rate, in contact.

``igbt papersim --stability-map`` runs the paper's contact scenario (Table I: a step of
``f_l`` on the leader from t = 0, a wall of ``K_env`` for the follower from t = 1 s) for SPBT,
FRBT, IGBT and the delay-aware IGBT (:mod:`server.control.delay_shaping`) at every one-way delay
(both directions the same) and high-level rate of the grid, for both discretisations of the
position controllers' derivative, and writes docs/delay.md with a table and figures.

The classification (:func:`classify`) looks at the last second of the run, split into two
halves W1 and W2, with ``f_op = -u_l`` the force the operator feels and ``f_wall`` the wall's
force on the follower:

- ``diverged``: a state left the sane bound or became non-finite;
- ``lost contact``: the follower touches the wall in less than half of W2 (it bounced off and
  the operator's push is not rendered);
- ``growing``: the peak-to-peak of ``f_op`` in W2 is more than 1.2 x that in W1, and above
  2 % of ``f_l``;
- ``limit cycle``: the peak-to-peak of ``f_op`` in W2 is above 5 % of ``f_l`` (an oscillation
  the operator feels, after 2 s in contact);
- otherwise ``stable``.

The contact-force error is the RMS of ``f_op - f_wall`` over W2, relative to ``f_l`` (0 = the
operator feels exactly the wall's force; ``alpha = 1``).
"""

from __future__ import annotations

import math
import os
import time
from pathlib import Path

import msgspec
import numpy as np

from server.control.delay_shaping import SAFE_ENVELOPE_MS, shaping_for
from server.control.laws import ControlMode
from server.papersim.sim import MAP_LAWS, PaperSimParams, RunSpec, RunTrace, simulate_runs

DELAYS_MS: tuple[float, ...] = (0.0, 5.0, 10.0, 20.0, 30.0, 50.0, 75.0, 100.0)
RATES_HZ: tuple[float, ...] = (250.0, 500.0, 1000.0)
DISCRETISATIONS: tuple[str, ...] = ("measurement", "error")
LABELS = MAP_LAWS
"""The map's rows: the three laws of the paper and the delay-aware IGBT (sim.MAP_LAWS)."""

LIMIT_CYCLE_REL = 0.05
GROWTH_RATIO = 1.2
GROWTH_FLOOR_REL = 0.02
CONTACT_FRACTION = 0.5


class Cell(msgspec.Struct, frozen=True):
    """One (law, rate, delay) run of the map."""

    law: str
    """spbt, frbt, igbt, or igbt-da (the delay-aware IGBT)."""
    derivative_on: str
    f1_hz: float
    delay_ms: float
    status: str
    """stable, limit cycle, growing, lost contact, or diverged."""
    stable: bool
    force_error: float | None
    """RMS of (felt force - wall force) over the last 0.5 s, relative to f_l."""
    oscillation: float | None
    """Peak-to-peak of the felt force over the last 0.5 s, relative to f_l."""
    position_error_mrad: float | None
    """Mean y_l - y_f over the last 0.5 s."""
    free_speed_rad_s: float | None
    """y_f at contact / contact time: free-motion operability."""


def classify(trace: RunTrace, params: PaperSimParams) -> tuple[str, float | None, float | None]:
    """``(status, contact-force error, oscillation)`` of one run (see the module docstring)."""
    t, y_l, y_f = trace.t_s, trace.y_l_rad, trace.y_f_rad
    f_l = abs(params.force_n_m)
    if (
        not (np.all(np.isfinite(y_l)) and np.all(np.isfinite(y_f)))
        or max(np.max(np.abs(y_l)), np.max(np.abs(y_f))) >= params.divergence_bound_rad
    ):
        return "diverged", None, None
    end = t[-1]
    w1 = (t >= end - 1.0) & (t < end - 0.5)
    w2 = t >= end - 0.5
    f_op = -np.asarray(trace.u_l)
    penetration = y_f - trace.y_env_rad
    f_wall = params.k_env_n_m_per_rad * np.maximum(penetration, 0.0)
    err = float(np.sqrt(np.mean((f_op[w2] - f_wall[w2]) ** 2)) / f_l)
    p2p_2 = float(np.ptp(f_op[w2]) / f_l)
    p2p_1 = float(np.ptp(f_op[w1]) / f_l)
    if np.mean(penetration[w2] > 0.0) < CONTACT_FRACTION:
        return "lost contact", err, p2p_2
    if p2p_2 > GROWTH_RATIO * p2p_1 and p2p_2 > GROWTH_FLOOR_REL:
        return "growing", err, p2p_2
    if p2p_2 > LIMIT_CYCLE_REL:
        return "limit cycle", err, p2p_2
    return "stable", err, p2p_2


class StabilityMapConfig(msgspec.Struct, frozen=True, kw_only=True):
    delays_ms: tuple[float, ...] = DELAYS_MS
    rates_hz: tuple[float, ...] = RATES_HZ
    discretisations: tuple[str, ...] = DISCRETISATIONS
    duration_s: float = 4.0
    """Contact at 1 s, so 3 s in contact; the classification looks at the last second."""
    out_path: str | None = "docs/delay.md"
    image_dir: str = "docs/img"
    json_path: str | None = None
    quiet: bool = False

    def __post_init__(self) -> None:
        if not self.delays_ms or any(not (math.isfinite(d) and 0 <= d <= 1000) for d in self.delays_ms):
            raise ValueError(f"--map-delays {self.delays_ms!r}: give one-way delays within 0..1000 ms")
        if not self.rates_hz or any(not (math.isfinite(r) and 0 < r <= 10000) for r in self.rates_hz):
            raise ValueError(f"--map-rates {self.rates_hz!r}: give high-level rates within 0..10000 Hz")
        if any(d not in DISCRETISATIONS for d in self.discretisations) or not self.discretisations:
            raise ValueError(f"--map-derivative {self.discretisations!r}: use measurement and/or error")
        if not 2.0 <= self.duration_s <= 60.0:
            raise ValueError(f"--map-duration {self.duration_s:g}: give 2..60 s (contact is at 1 s)")


class StabilityMap(msgspec.Struct, frozen=True):
    config: StabilityMapConfig
    cells: list[Cell]
    runtime_s: float
    load_1min: float
    cpu_s: float = 0.0
    """CPU time of this process for the map (the wall time grows with the machine's load)."""

    def cell(self, law: str, derivative_on: str, f1_hz: float, delay_ms: float) -> Cell:
        return next(
            c
            for c in self.cells
            if c.law == law and c.derivative_on == derivative_on and c.f1_hz == f1_hz and c.delay_ms == delay_ms
        )


def specs_for(config: StabilityMapConfig) -> list[RunSpec]:
    specs = []
    for law in LABELS:
        method = ControlMode.IGBT if law == "igbt-da" else ControlMode(law)
        for f in config.rates_hz:
            for d in config.delays_ms:
                shaping = shaping_for(method, d, f) if law == "igbt-da" else None
                specs.append(RunSpec(method, f, d, d, shaping))
    return specs


def params_for(config: StabilityMapConfig, derivative_on: str) -> PaperSimParams:
    return PaperSimParams(
        duration_s=config.duration_s,
        derivative_on="error" if derivative_on == "error" else "measurement",
        f1_hz=tuple(config.rates_hz),
    )


def run_map(config: StabilityMapConfig) -> tuple[StabilityMap, dict[str, list[RunTrace]]]:
    """Every cell of the map, and the traces per discretisation (for the figures)."""
    started, cpu = time.perf_counter(), time.process_time()
    load = os.getloadavg()[0]
    cells: list[Cell] = []
    traces: dict[str, list[RunTrace]] = {}
    specs = specs_for(config)
    for disc in config.discretisations:
        params = params_for(config, disc)
        runs = simulate_runs(params, specs)
        traces[disc] = runs
        for sp, tr in zip(specs, runs, strict=True):
            status, err, osc = classify(tr, params)
            k_c = round(params.contact_time_s * params.edge_hz)
            speed = float(tr.y_f_rad[k_c] / params.contact_time_s) if np.isfinite(tr.y_f_rad[k_c]) else None
            w2 = tr.t_s >= tr.t_s[-1] - 0.5
            pos = float(np.mean(tr.y_l_rad[w2] - tr.y_f_rad[w2]) * 1e3) if status != "diverged" else None
            cells.append(
                Cell(sp.label, disc, sp.f1_hz, sp.delay_lf_ms, status, status == "stable", err, osc, pos, speed)
            )
    return StabilityMap(config, cells, time.perf_counter() - started, load, time.process_time() - cpu), traces


def envelope_from_map(result: StabilityMap) -> dict[tuple[str, bool], dict[float, float]]:
    """Per (law, delay-aware) and rate: the largest delay up to which every mapped delay was stable
    in every discretisation of the map (-1: not even the smallest)."""
    out: dict[tuple[str, bool], dict[float, float]] = {}
    delays = sorted(result.config.delays_ms)
    for law in LABELS:
        key = ("igbt", True) if law == "igbt-da" else (law, False)
        out[key] = {}
        for f in result.config.rates_hz:
            bound = -1.0
            for d in delays:
                if all(result.cell(law, disc, f, d).stable for disc in result.config.discretisations):
                    bound = d
                else:
                    break
            out[key][f] = bound
    return out


# -- the document ------------------------------------------------------------------------------
_SYMBOL = {"stable": "✓", "limit cycle": "LC", "growing": "GROW", "lost contact": "LOST", "diverged": "DIV"}


def _fmt(x: float | None, digits: int = 2) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def map_table(result: StabilityMap, disc: str) -> list[str]:
    delays = result.config.delays_ms
    head = "| law | F1 [Hz] | " + " | ".join(f"{d:g} ms" for d in delays) + " |"
    lines = [head, "|---|---:|" + "---|" * len(delays)]
    for law in LABELS:
        for f in result.config.rates_hz:
            row = []
            for d in delays:
                c = result.cell(law, disc, f, d)
                row.append(f"{_SYMBOL[c.status]} {_fmt(c.force_error)}")
            name = "IGBT delay-aware" if law == "igbt-da" else law.upper()
            lines.append(f"| {name} | {f:g} | " + " | ".join(row) + " |")
    return lines


def envelope_table(env: dict[tuple[str, bool], dict[float, float]], rates: tuple[float, ...]) -> list[str]:
    lines = ["| law | " + " | ".join(f"{r:g} Hz" for r in rates) + " |", "|---|" + "---:|" * len(rates)]
    for (law, da), by_rate in env.items():
        name = "IGBT delay-aware" if da else law.upper()
        lines.append(
            f"| {name} | " + " | ".join("none" if by_rate[r] < 0 else f"≤ {by_rate[r]:g} ms" for r in rates) + " |"
        )
    return lines


def write_doc(result: StabilityMap, traces: dict[str, list[RunTrace]], config: StabilityMapConfig) -> Path:
    """docs/delay.md and its figures."""
    from server.papersim.plot import plot_delay_traces, plot_stability_map

    assert config.out_path is not None
    out = Path(config.out_path)
    img = Path(config.image_dir)
    rel = Path(os.path.relpath(img, out.parent)).as_posix()
    pngs = {}
    for disc in config.discretisations:
        pngs[disc] = plot_stability_map(result, disc, img / f"delay-map-{disc}.png")
    before_after = None
    if "error" in config.discretisations and 250.0 in config.rates_hz and 50.0 in config.delays_ms:
        before_after = plot_delay_traces(
            [
                tr
                for tr in traces["error"]
                if tr.method is ControlMode.IGBT and tr.f1_hz == 250.0 and tr.spec and tr.spec.delay_lf_ms == 50.0
            ],
            img / "delay-igbt-before-after.png",
            params_for(config, "error"),
            title="IGBT at 250 Hz, 50 ms one-way, derivative on the error",
        )
    env = envelope_from_map(result)
    agrees = all(SAFE_ENVELOPE_MS.get(k, {}).get(r) == v for k, by in env.items() for r, v in by.items()) and set(
        env
    ) == set(SAFE_ENVELOPE_MS)
    parts = [
        _INTRO.format(
            runtime=result.runtime_s,
            cpu=result.cpu_s,
            load=result.load_1min,
            cores=os.cpu_count() or 0,
            runs=len(result.cells),
        )
    ]
    for disc in config.discretisations:
        parts.append(f"### Derivative on the {disc}\n")
        parts.append(_DISC_NOTE[disc])
        parts.extend(map_table(result, disc))
        parts.append(f"\n![stability map, derivative on the {disc}]({rel}/{pngs[disc].name})\n")
    parts.append(_ENVELOPE.format(agrees="matches" if agrees else "DOES NOT match (update it)"))
    parts.extend(envelope_table(env, config.rates_hz))
    parts.append(_METHOD)
    if before_after is not None:
        parts.append(f"![plain vs delay-aware IGBT]({rel}/{before_after.name})\n")
    parts.append(_transparency(result))
    parts.append(_FOOTER)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(parts))
    return out


def _transparency(result: StabilityMap) -> str:
    """Free-motion speed and contact-force error of plain vs delay-aware IGBT, per discretisation."""
    lines = [
        "\n### What the shaping costs: transparency\n",
        "Free-motion speed `y_f(1 s) / 1 s` (operability: the faster, the lighter the leader feels) and "
        "contact-force error (RMS, relative to `f_l`), plain IGBT / delay-aware IGBT, at 1 kHz:\n",
        "| derivative on | delay [ms] | free speed [rad/s] | contact-force error |",
        "|---|---:|---|---|",
    ]
    rate = 1000.0 if 1000.0 in result.config.rates_hz else result.config.rates_hz[-1]
    for disc in result.config.discretisations:
        for d in result.config.delays_ms:
            p, s = result.cell("igbt", disc, rate, d), result.cell("igbt-da", disc, rate, d)
            lines.append(
                f"| {disc} | {d:g} | {_fmt(p.free_speed_rad_s, 3)} / {_fmt(s.free_speed_rad_s, 3)} "
                f"| {_fmt(p.force_error, 3)} / {_fmt(s.force_error, 3)} |"
            )
    return "\n".join(lines) + "\n"


def format_summary(result: StabilityMap) -> str:
    """The maps as plain text (what the command prints)."""
    out = []
    for disc in result.config.discretisations:
        out.append(f"derivative on the {disc} (cells: status and contact-force error / f_l)")
        out.extend(map_table(result, disc))
    out.append(f"{len(result.cells)} runs in {result.runtime_s:.1f} s (1-min load {result.load_1min:.2f})")
    return "\n".join(out)


def main(config: StabilityMapConfig) -> StabilityMap:
    result, traces = run_map(config)
    if config.out_path:
        write_doc(result, traces, config)
    if config.json_path:
        path = Path(config.json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(msgspec.json.format(msgspec.json.encode(result), indent=2) + b"\n")
    if not config.quiet:
        print(format_summary(result))
        for label, p in (("doc", config.out_path), ("json", config.json_path)):
            if p:
                print(f"{label}: {p}")
    return result


_INTRO = """\
# Delay and the control laws: stability map and delay-aware IGBT

<!-- Generated by `igbt papersim --stability-map` from the simulation's own output; do not edit by hand. -->

Issue 16 part 4. `igbt papersim` has a one-way delay between the arms (`--delay-ms`, or
`--delay-lf-ms` / `--delay-fl-ms` per direction): at each high-level tick both arms' states are
sampled; the follower's sample reaches the leader's side `d_fl` later and the leader's the
follower's side `d_lf` later, exactly (on the 10 kHz edge grid), and the law is computed on
arrival from the arrived sample and the receiving arm's latest own one, as the coordinator
does (it computes on every new state). 0 ms is the paper's sampled loop, bit for bit.

**The scenario** is the paper's contact scenario (Table I): a step `f_l = 0.01 N*m` on the
leader from t = 0, a wall of `K_env = 1e4 N*m/rad` for the follower from t = 1 s, 4 s in all.
The grid: SPBT, FRBT, IGBT and the delay-aware IGBT (below) x one-way delay
{{0, 5, 10, 20, 30, 50, 75, 100}} ms (both directions the same) x high-level rate {{250, 500, 1000}} Hz,
for both discretisations of the position controllers' derivative (docs/paper-reproduction.md
explains why that choice matters).

**The criterion.** Over the last second (2-3 s after contact), split in halves W1 and W2, with
`f_op = -u_l` the force the operator feels and `f_wall` the wall's force: *DIV* a state left
+-1000 rad; *LOST* the follower touches the wall in less than half of W2 (it bounced off: the
push is not rendered); *GROW* the peak-to-peak of `f_op` in W2 exceeds 1.2 x that in W1 and
2 % of `f_l`; *LC* (limit cycle) the peak-to-peak of `f_op` in W2 exceeds 5 % of `f_l`, an
oscillation the operator feels after two seconds in contact; otherwise stable (✓). Each cell
gives the status and the **contact-force error**: the RMS of `f_op - f_wall` over W2 relative
to `f_l` (0 = the operator feels exactly the wall; `alpha = 1`).

**Runtime.** `igbt papersim --stability-map` ran its {runs} runs (4 laws x 24 cells x 2
discretisations) in {runtime:.1f} s wall, {cpu:.1f} s CPU, on this machine ({cores} cores,
shared with other work; 1-minute load average {load:.2f} at the start), vectorised with numpy
in one process.

## The stability maps
"""

_DISC_NOTE = {
    "measurement": (
        "papersim's default (`u = Kp (r - y) - Kd dy/dt`). Table I's controllers are heavily "
        "overdamped (`Kd / (2 sqrt(Kp J))` = 10), the follower's effort is smooth, and SPBT and IGBT "
        "stay stable to 100 ms; FRBT bounces off the wall (its leader is a current servo fed the "
        "follower's effort, which rises to about `Kp * lag` at impact) and does not come back within the run.\n"
    ),
    "error": (
        "`u = Kp e + Kd de/dt`: every goal step gives the follower a derivative kick, so its effort, "
        "which is IGBT's gate, carries fast content. The delay turns that into energy pumped into the "
        "leader whenever the gate binds: at 250 Hz plain IGBT limit-cycles at the wall or bounces off it "
        "from 5 ms on (the 20 ms cell happens to stay stable: the kicks alias with the 4 ms tick), at 500 Hz "
        "it bounces off at 75 ms. FRBT diverges. This is the stress case the delay-aware IGBT is made for.\n"
    ),
}

_ENVELOPE = """
## The safe envelope

The largest one-way delay up to which every mapped delay was stable in both discretisations
(`envelope_from_map`). `server/control/delay_shaping.py` keeps it as `SAFE_ENVELOPE_MS`, which
`envelope_verdict(law, measured_one_way_ms, rate_hz, compensated=...)` reads so that the
coordinator and the UI can warn; the table in the code {agrees} this run. Between mapped rates
the lower rate's bound applies; below 250 Hz nothing is known (outside).
"""

_METHOD = """
## Beyond the paper: delay-aware IGBT

**Why plain IGBT goes unstable with delay.** When the gate binds, the leader's input is the
clamp `+-|alpha u_f(t - d)|`: the follower's effort one delay ago, applied to the operator like
FRBT does. A sustained contact force passes through that unharmed, but any fast content of
`u_f` (the derivative kicks of the follower's position loop, an oscillation at the wall) comes
back to the leader late, out of phase with the leader's motion: negative damping. With the
error-derivative controllers that is enough for a limit cycle at the wall from 5 ms at 250 Hz.

**What it does** (`server/control/delay_shaping.py`, pure logic; `shaping_for(law, delay_ms,
rate_hz)` gives the parameters, `DelayAwareGate.apply` shapes the leader's intent). With the
round trip `T = d_lf + d_fl`:

1. the gate opens wider: `g(T) = 1 + min(1, T / 10 ms)` times `|alpha (u_f - u_ff)|`, so in
   contact the leader's own damped position loop (which tracks `y_f / beta`) renders the wall,
   not the clamp;
2. the gate is low-passed with `tau(T) = 4 T` (a first-order filter at the high-level rate): the
   leader gets the follower's effort averaged over several round trips, so the delayed fast part
   never reaches the operator while a sustained contact force does, in full.

At 0 ms both are the identity: plain IGBT, bit for bit; both grow monotonically with the delay.
Chosen from measurements in papersim: scaling the leader's position stiffness down (goal
`y_l + s (y_f - y_l)`) stabilised some cells but leaves a static force error of `1/s - 1`
(the follower pushes `1/s` times harder than the operator); a smaller gate gain (`g < 1`)
made things worse; the low-pass alone (`tau = T`) fixed 500 Hz and 1 kHz but not 250 Hz; `4 T`
with a gain of 1.5 left one cell (250 Hz, 30 ms); `4 T` with a gain up to 2 (this method) and
`8 T` with 1.5 were stable everywhere.

**Before and after** (error-derivative controllers, the stress case; felt force and position error):
"""

_FOOTER = """
**What it costs.** The wider gate makes the leader heavier in free motion by up to the gate
gain (the operator feels up to twice the follower's free-motion effort) and the low-pass makes
the gate open later at a fresh contact (by about `4 T`): the first contact feels softer for a
few round trips. In the settled contact the force error is the same as plain IGBT's.

Regenerate with `igbt papersim --stability-map` (writes this file and `docs/img/delay-*.png`;
`--map-delays`, `--map-rates`, `--map-derivative`, `--map-duration`, `--map-out`,
`--map-json` change the grid and the outputs).
"""
