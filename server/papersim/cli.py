"""Reproduce the paper's numerical simulation (Sec. IV-A, Table I, Fig. 4).

A step torque f_l pushes the leader from t = 0; from the contact time the
follower meets an environment of stiffness K_env at the position it had then.
SPBT, FRBT and IGBT run at each high-level rate F1. Defaults are Table I.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import msgspec

from server.papersim.metrics import RunMetrics, compute_metrics
from server.papersim.plot import plot_traces
from server.papersim.sim import PaperSimParams, simulate


class PaperSimConfig(msgspec.Struct, frozen=True, kw_only=True):
    params: PaperSimParams = PaperSimParams()
    json_path: str | None = None
    plot_path: str | None = None
    quiet: bool = False


class PaperSimResult(msgspec.Struct, frozen=True):
    params: PaperSimParams
    runs: list[RunMetrics]


def main(config: PaperSimConfig) -> PaperSimResult:
    """Run the simulation, write the requested JSON and PNG, return the metrics."""
    params = config.params
    traces = simulate(params)
    result = PaperSimResult(
        params, [compute_metrics(t, params.contact_time_s, params.divergence_bound_rad) for t in traces]
    )
    if config.json_path:
        path = Path(config.json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        # Strict JSON: a diverged run's non-finite metrics become null, and "diverged" says why.
        path.write_bytes(msgspec.json.format(msgspec.json.encode(result), indent=2) + b"\n")
    if config.plot_path:
        plot_traces(
            traces,
            config.plot_path,
            params.contact_time_s,
            title=f"papersim: derivative on {params.derivative_on}"
            + (f", filtered at {params.derivative_filter_hz:g} Hz" if params.derivative_filter_hz else ""),
        )
    if not config.quiet:
        print(format_table(result.runs))
        for label, p in (("json", config.json_path), ("plot", config.plot_path)):
            if p:
                print(f"{label}: {p}")
    return result


def format_table(runs: list[RunMetrics]) -> str:
    head = (
        f"{'method':6} {'F1 [Hz]':>8} {'speed [rad/s]':>14} {'error [mrad]':>13} "
        f"{'rebound [mrad]':>15} {'penetration [mrad]':>19} diverged"
    )
    rows = [head]
    for m in runs:
        rows.append(
            f"{m.method:6} {m.f1_hz:8g} {m.free_speed_rad_s:14.4f} {m.contact_error_rad * 1e3:13.3f} "
            f"{m.rebound_rad * 1e3:15.3f} {m.penetration_rad * 1e3:19.4f} {m.diverged}"
        )
    return "\n".join(rows)


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = PaperSimParams()
    p.add_argument(
        "--f1",
        type=float,
        action="append",
        metavar="HZ",
        help=f"high-level rate F1 (repeatable; default {' and '.join(f'{f:g}' for f in d.f1_hz)})",
    )
    p.add_argument("--force", type=float, default=d.force_n_m, metavar="NM", help="step torque f_l on the leader [N*m]")
    p.add_argument("--kp", type=float, default=d.kp, help="P gain of both position controllers [N*m/rad]")
    p.add_argument("--kd", type=float, default=d.kd, help="D gain of both position controllers [N*m*s/rad]")
    p.add_argument("--inertia", type=float, default=d.inertia_kg_m2, help="moment of inertia J [kg*m^2]")
    p.add_argument("--damping", type=float, default=d.damping_n_m_s_per_rad, help="viscous damping D [N*m*s/rad]")
    p.add_argument("--kenv", type=float, default=d.k_env_n_m_per_rad, help="environment stiffness [N*m/rad]")
    p.add_argument("--edge-hz", type=float, default=d.edge_hz, help="edge-controller rate F2 [Hz]")
    p.add_argument("--contact-time", type=float, default=d.contact_time_s, help="time of contact [s]")
    p.add_argument("--duration", type=float, default=d.duration_s, help="simulated time [s]")
    p.add_argument(
        "--derivative",
        choices=("error", "measurement"),
        default=d.derivative_on,
        help="discretisation of C = Kd s + Kp: differentiate the error or only the measurement",
    )
    p.add_argument(
        "--derivative-filter-hz",
        type=float,
        default=d.derivative_filter_hz,
        help="first-order low-pass on the derivative term, 0 = none",
    )
    p.add_argument(
        "--delay-ticks", type=int, default=d.delay_ticks, help="transport delay of the high level in F1 ticks"
    )
    p.add_argument(
        "--delay-ms",
        type=float,
        default=d.delay_ms,
        metavar="MS",
        help="one-way network delay between the arms, both directions [ms] (0..1000; docs/delay.md)",
    )
    p.add_argument("--delay-lf-ms", type=float, metavar="MS", help="leader to follower delay [ms] (default --delay-ms)")
    p.add_argument("--delay-fl-ms", type=float, metavar="MS", help="follower to leader delay [ms] (default --delay-ms)")
    p.add_argument("--json", dest="json_path", metavar="PATH", help="write {params, runs} metrics as JSON")
    p.add_argument("--plot", dest="plot_path", metavar="PATH", help="write a Fig. 4-style PNG")
    m = p.add_argument_group(
        "stability map",
        "--stability-map sweeps SPBT, FRBT, IGBT and the delay-aware IGBT x one-way delay x rate in the "
        "contact scenario and writes docs/delay.md (the other options above are ignored)",
    )
    m.add_argument("--stability-map", action="store_true", help="run the stability map instead of one simulation")
    m.add_argument("--map-delays", type=float, nargs="+", metavar="MS", help="one-way delays [ms]")
    m.add_argument("--map-rates", type=float, nargs="+", metavar="HZ", help="high-level rates [Hz]")
    m.add_argument(
        "--map-derivative", nargs="+", choices=("measurement", "error"), help="discretisations (default both)"
    )
    m.add_argument("--map-duration", type=float, metavar="S", help="simulated time per run [s] (default 4)")
    m.add_argument("--map-out", metavar="PATH", help="markdown to write (default docs/delay.md; 'none' = none)")
    m.add_argument("--map-image-dir", metavar="DIR", help="folder for the figures (default docs/img)")
    m.add_argument("--map-json", metavar="PATH", help="write every cell as JSON")


def config_from_args(args: argparse.Namespace) -> PaperSimConfig:
    try:
        params = PaperSimParams(
            f1_hz=tuple(args.f1) if args.f1 else PaperSimParams().f1_hz,
            force_n_m=args.force,
            kp=args.kp,
            kd=args.kd,
            inertia_kg_m2=args.inertia,
            damping_n_m_s_per_rad=args.damping,
            k_env_n_m_per_rad=args.kenv,
            edge_hz=args.edge_hz,
            contact_time_s=args.contact_time,
            duration_s=args.duration,
            derivative_on=args.derivative,
            derivative_filter_hz=args.derivative_filter_hz,
            delay_ticks=args.delay_ticks,
            delay_ms=args.delay_ms,
            delay_lf_ms=args.delay_lf_ms,
            delay_fl_ms=args.delay_fl_ms,
        )
    except ValueError as exc:
        from agents.errors import ConfigError

        raise ConfigError(str(exc)) from None
    return PaperSimConfig(params=params, json_path=args.json_path, plot_path=args.plot_path)


def map_config_from_args(args: argparse.Namespace):
    from server.papersim.stability import StabilityMapConfig

    d = StabilityMapConfig()
    try:
        return StabilityMapConfig(
            delays_ms=tuple(args.map_delays) if args.map_delays else d.delays_ms,
            rates_hz=tuple(args.map_rates) if args.map_rates else d.rates_hz,
            discretisations=tuple(args.map_derivative) if args.map_derivative else d.discretisations,
            duration_s=args.map_duration if args.map_duration is not None else d.duration_s,
            out_path=None if args.map_out == "none" else (args.map_out or d.out_path),
            image_dir=args.map_image_dir or d.image_dir,
            json_path=args.map_json,
        )
    except ValueError as exc:
        from agents.errors import ConfigError

        raise ConfigError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    if args.stability_map:
        from server.papersim.stability import main as map_main

        map_main(map_config_from_args(args))
        return 0
    main(config_from_args(args))
    return 0
