"""Run the paper's actuator-module experiment (Sec. IV-B, Fig. 5-6) through the whole stack.

`igbt experiment pair` starts a Zenoh router, the coordinator and both agents as
real processes on a free loopback port, with the XM430-W350 pair emulated
behind ptys (configs/xm430_pair.toml, factory gains). A virtual operator
pushes the leader's link with a constant torque; the follower meets the
obstacle. Writes the metrics and series as JSON and a Fig. 6-style PNG.

`igbt experiment report` runs SPBT, FRBT and IGBT at 1 kHz and 100 Hz and
regenerates docs/experiment-pair.md with its figures in docs/img/.

Examples:
  igbt experiment pair --mode igbt --rate 1000 --json out/igbt.json --plot out/igbt.png
  igbt experiment pair --mode spbt --rate 100 --torque 0.2 --obstacle 0.6 --duration 8
  igbt experiment report
"""

from __future__ import annotations

import argparse

from server.experiments.pair import MODES, PairExperimentConfig, PairResult, run_pair, summary_line, write_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="experiment", metavar="EXPERIMENT", required=True)
    d = PairExperimentConfig()
    pair = sub.add_parser(
        "pair",
        help="one run of the actuator-module experiment",
        description="One run: push the leader, the follower meets the obstacle.",
    )
    pair.add_argument("--mode", choices=MODES, default=d.mode, help="control law (default igbt)")
    pair.add_argument(
        "--rate",
        type=float,
        default=d.rate_hz,
        metavar="HZ",
        help=f"both agents' loop rate (default {d.rate_hz:g}; the paper uses 1000 and 100)",
    )
    pair.add_argument(
        "--torque",
        type=float,
        default=d.torque_n_m,
        metavar="NM",
        help=f"operator's torque on the leader link from t = 0 [N*m] (default {d.torque_n_m:g})",
    )
    pair.add_argument(
        "--obstacle", type=float, metavar="RAD", help="angle of the follower's obstacle [rad] (default: the config's)"
    )
    pair.add_argument(
        "--duration",
        type=float,
        default=d.duration_s,
        metavar="S",
        help=f"recorded time after the push [s] (default {d.duration_s:g})",
    )
    damping = pair.add_mutually_exclusive_group()
    damping.add_argument(
        "--damping",
        type=float,
        default=d.damping_n_m_s_per_rad,
        metavar="NMS",
        help="viscous friction of both links [N*m*s/rad] (default "
        f"{d.damping_n_m_s_per_rad:g}, the proposed value; see docs/experiment-pair.md)",
    )
    damping.add_argument(
        "--config-damping",
        action="store_true",
        help="keep the base config's link friction (configs/xm430_pair.toml: 0.02)",
    )
    pair.add_argument(
        "--config", default="", metavar="FILE", help="base rig config (default: the shipped configs/xm430_pair.toml)"
    )
    pair.add_argument(
        "--emulators",
        choices=("threads", "processes"),
        default=d.emulators,
        help="emulated buses in threads of this process or as `igbt emulate` processes",
    )
    pair.add_argument(
        "--delay-ms",
        type=float,
        default=d.delay_ms,
        metavar="MS",
        help="one-way delay between the leader's site and the follower, both directions [ms] (0..500; "
        "the follower agent goes through a delaying relay; docs/delay.md)",
    )
    pair.add_argument(
        "--delay-lf-ms", type=float, metavar="MS", help="leader to follower delay [ms] (default --delay-ms)"
    )
    pair.add_argument(
        "--delay-fl-ms", type=float, metavar="MS", help="follower to leader delay [ms] (default --delay-ms)"
    )
    pair.add_argument(
        "--delay-compensation",
        choices=("auto", "off"),
        default=d.delay_compensation,
        help="shape an IGBT leader's gate with the measured delay (auto, the default) or not (off; docs/delay.md)",
    )
    pair.add_argument("--json", dest="json_path", metavar="PATH", help="write metrics and series as JSON")
    pair.add_argument("--plot", dest="plot_path", metavar="PATH", help="write a Fig. 6-style PNG")
    rep = sub.add_parser(
        "report",
        help="regenerate docs/experiment-pair.md (SPBT, FRBT, IGBT at 1 kHz and 100 Hz)",
        description="Run every case and regenerate the comparison with the paper.",
    )
    from server.experiments.report import add_arguments as add_report_arguments

    add_report_arguments(rep)


def config_from_args(args: argparse.Namespace) -> PairExperimentConfig:
    return PairExperimentConfig(
        mode=args.mode,
        rate_hz=args.rate,
        torque_n_m=args.torque,
        obstacle_rad=args.obstacle,
        duration_s=args.duration,
        damping_n_m_s_per_rad=None if args.config_damping else args.damping,
        base_config=args.config,
        emulators=args.emulators,
        delay_ms=args.delay_ms,
        delay_lf_ms=args.delay_lf_ms,
        delay_fl_ms=args.delay_fl_ms,
        delay_compensation=args.delay_compensation,
        json_path=args.json_path,
        plot_path=args.plot_path,
    )


def _sigterm_as_interrupt() -> None:
    """SIGTERM stops an experiment like Ctrl+C: the rig's processes are stopped in the safe order."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():

        def _raise(*_):
            raise KeyboardInterrupt

        signal.signal(signal.SIGTERM, _raise)


def run(args: argparse.Namespace) -> int:
    _sigterm_as_interrupt()
    if args.experiment == "report":
        from server.experiments.report import config_from_args as report_config
        from server.experiments.report import main as report_main

        report_main(report_config(args))
        return 0
    pair_main(config_from_args(args))
    return 0


def pair_main(cfg: PairExperimentConfig) -> PairResult:
    """``igbt experiment pair``: run once, write the requested JSON and PNG, print a summary."""
    result = run_pair(cfg)
    if cfg.json_path:
        write_json(result, cfg.json_path)
    if cfg.plot_path:
        from server.experiments.plot import plot_pair  # matplotlib only when a plot is asked for

        plot_pair(result, cfg.plot_path)
    if not cfg.quiet:
        print(summary_line(result))
        for label, p in (("json", cfg.json_path), ("plot", cfg.plot_path)):
            if p:
                print(f"{label}: {p}")
    return result
