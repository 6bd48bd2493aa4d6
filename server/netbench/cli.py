"""``igbt netbench``: teleop across impaired networks, a matrix of delay x loss per transport.

Runs a whole emulated rig across three network namespaces (server/netbench/rig.py: leader and
follower agents on "their" machines, router and coordinator on a third), impairs both arms'
links with the product's own packet relay (server/netbench/tun_link.py) and measures each cell:
holds per minute, the longest hold, latency p50 / p99, tracking error and the agents' rate. Then
it pulls the follower's cable once per transport. It needs root (network namespaces).

    sudo .venv/bin/igbt netbench --doc docs/multi-host.md --plot docs/img/netbench.png
    sudo .venv/bin/igbt netbench --quick            # 2 x 2 cells, 4 s each: a smoke run
"""

from __future__ import annotations

import argparse
import logging
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

import msgspec

from agents import cli_types
from agents.config import load_rig
from agents.errors import IgbtError
from server.netbench import netns, report
from server.netbench.impairment import Impairment
from server.netbench.rig import EMULATED_BUS_TOLERANCE, NetnsRig, cut_follower_link, measure, rig_variant

logger = logging.getLogger(__name__)


class NetbenchConfig(msgspec.Struct, frozen=True, kw_only=True):
    config: str = "xm430_pair"
    delays_ms: tuple[float, ...] = (0.0, 10.0, 25.0, 50.0)
    losses: tuple[float, ...] = (0.0, 0.01, 0.05, 0.10)
    jitter_ms: float = 5.0
    """Jitter on every cell with a delay (the 0 ms row is the clean LAN)."""
    window_s: float = 10.0
    settle_s: float = 1.5
    transports: tuple[str, ...] = ("auto", "off")
    settings: tuple[tuple[str, str], ...] = ()
    cut_s: float = 1.0
    nice: int = 0
    seed: int = 1
    json_path: str | None = None
    doc_path: str | None = None
    plot_path: str | None = None
    section: str = ""


def _floats(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: give numbers separated by commas, e.g. 0,10,25") from None
    if not values or any(v < 0 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: give at least one number, none negative")
    return values


def _setting(text: str) -> tuple[str, str]:
    key, sep, value = text.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: give KEY=TOML_VALUE, e.g. deadman_ms=150.0")
    return key.strip(), value.strip()


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = NetbenchConfig()
    p.add_argument("--config", type=cli_types.rig_config, default=d.config, help="rig (default xm430_pair)")
    p.add_argument("--delays", type=_floats, help="one-way delays per link, ms (default 0,10,25,50)")
    p.add_argument("--losses", type=_floats, help="packet loss in each direction, %% (default 0,1,5,10)")
    p.add_argument("--jitter-ms", type=cli_types.non_negative_float, default=d.jitter_ms)
    p.add_argument("--window-s", type=cli_types.positive_float, default=d.window_s, help="measured seconds per cell")
    p.add_argument(
        "--transport",
        action="append",
        choices=list(report.TRANSPORTS),
        dest="transports",
        help="auto = UDP samples beside TCP (shipped), off = TCP only, udp = Zenoh's UDP link only "
        "(repeatable; default auto and off)",
    )
    p.add_argument("--set", action="append", type=_setting, default=[], metavar="KEY=VALUE", help="rig setting")
    p.add_argument("--cut-s", type=cli_types.non_negative_float, default=d.cut_s, help="cut length (0: no cut)")
    p.add_argument("--nice", type=int, default=d.nice, help="niceness of the rig's processes")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the links' random draws")
    p.add_argument("--quick", action="store_true", help="a smoke run: 0,10 ms x 0,5 %% loss, 4 s windows")
    p.add_argument("--json", dest="json_path", metavar="PATH", help="write every figure as JSON")
    p.add_argument("--doc", dest="doc_path", metavar="PATH", help="put the table between the netbench markers")
    p.add_argument("--plot", dest="plot_path", metavar="PATH", help="write the plot (PNG)")
    p.add_argument(
        "--section",
        default="",
        metavar="NAME",
        help="write between <!-- netbench:NAME:begin/end --> instead of the default markers",
    )


def run(args: argparse.Namespace) -> int:
    d = NetbenchConfig()
    quick = args.quick
    cfg = NetbenchConfig(
        config=args.config,
        delays_ms=args.delays or ((0.0, 10.0) if quick else d.delays_ms),
        losses=tuple(x / 100 for x in args.losses) if args.losses else ((0.0, 0.05) if quick else d.losses),
        jitter_ms=args.jitter_ms,
        window_s=4.0 if quick and args.window_s == d.window_s else args.window_s,
        transports=tuple(args.transports or d.transports),
        settings=tuple(args.set),
        cut_s=args.cut_s,
        nice=args.nice,
        seed=args.seed,
        json_path=args.json_path,
        doc_path=args.doc_path,
        plot_path=args.plot_path,
        section=args.section,
    )
    if any(x > 1 for x in cfg.losses):
        raise IgbtError(f"--losses {args.losses}: give percentages from 0 to 100")
    main(cfg, command="igbt netbench " + " ".join(shlex.quote(a) for a in sys.argv[2:]))
    return 0


def main(cfg: NetbenchConfig, command: str = "igbt netbench") -> report.Run:
    why = netns.unavailable(need_iptables=False)
    if why:
        raise IgbtError(f"igbt netbench runs the rig in network namespaces: {why}")
    netns.sweep_stale()
    started = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="igbt-netbench-") as tmp:
        src = Path(cfg.config)
        config = rig_variant(src, Path(tmp) / src.name, dict(cfg.settings), EMULATED_BUS_TOLERANCE)
        rig = load_rig(config)
        arm = next(iter(rig.arms.values()))
        result = report.Run(
            rig=rig.name,
            rate_hz=arm.rate_hz,
            deadman_ms=arm.deadman_ms,
            stale_ms=rig.coordinator.stale_ms,
            command=command,
            load="",
            started=started,
            duration_s=0.0,
        )
        loads = [os.getloadavg()[0]]
        for transport in cfg.transports:
            print(f"[netbench] {report.TRANSPORTS[transport]}: starting the rig across namespaces", flush=True)
            with NetnsRig(config, transport=transport, nice=cfg.nice, seed=cfg.seed) as r:
                r.start_operator()
                time.sleep(3.0)  # past every process's start-up burst
                for delay_ms in cfg.delays_ms:
                    for loss in cfg.losses:
                        jitter = cfg.jitter_ms if delay_ms > 0 else 0.0
                        imp = Impairment(delay_ms=delay_ms, jitter_ms=jitter, loss=loss)
                        r.impair(imp)
                        time.sleep(cfg.settle_s)
                        cell = report.cell_from(transport, delay_ms, jitter, loss, measure(r, cfg.window_s))
                        loads.append(os.getloadavg()[0])
                        result.cells.append(cell)
                        print(
                            f"[netbench] {report.TRANSPORTS[transport]}, {imp.describe()}: "
                            f"held {cell.held_fraction * 100:.1f} %, longest {cell.longest_hold_ms:.0f} ms, "
                            f"latency p50 {cell.latency_p50_ms:.1f} ms p99 {cell.latency_p99_ms:.1f} ms, "
                            f"rate {cell.rate_hz:.0f} Hz",
                            flush=True,
                        )
                r.impair()
                if cfg.cut_s > 0:
                    time.sleep(cfg.settle_s)
                    c = cut_follower_link(r, down_s=cfg.cut_s)
                    result.cuts.append(
                        report.CutResult(
                            transport=transport,
                            down_s=cfg.cut_s,
                            follower_hold_ms=c["follower_hold_ms"],
                            deadman_trip_ms=c["deadman_trip_ms"],
                            coordinator_gate_off_ms=c["coordinator_gate_off_ms"],
                            resumed_after_replug_ms=c["recovered_after_replug_ms"] if c["recovered"] else None,
                        )
                    )
                    print(f"[netbench] {report.TRANSPORTS[transport]}, cut {cfg.cut_s:g} s: {c}", flush=True)
    result.duration_s = time.monotonic() - t_start
    result.load = f"{min(loads):.1f}-{max(loads):.1f}"
    _write(cfg, result)
    for goal, ok, seen in report.goals(result):
        print(f"[netbench] {'met' if ok else 'NOT MET'}: {goal}: {seen}", flush=True)
    return result


def _write(cfg: NetbenchConfig, result: report.Run) -> None:
    if cfg.json_path:
        Path(cfg.json_path).write_bytes(msgspec.json.format(msgspec.json.encode(result)))
    plot_name = None
    if cfg.plot_path:
        report.plot(result, Path(cfg.plot_path))
        plot_name = (
            os.path.relpath(cfg.plot_path, Path(cfg.doc_path).parent) if cfg.doc_path else Path(cfg.plot_path).name
        )
    section = report.markdown(result, plot_name, cfg.section)
    if cfg.doc_path:
        report.replace_section(Path(cfg.doc_path), section, cfg.section)
    print(section, flush=True)
