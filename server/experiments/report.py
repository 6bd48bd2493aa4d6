"""Regenerate docs/experiment-pair.md (and its figures) from the experiment's own runs.

Runs SPBT, FRBT and IGBT at 1 kHz and 100 Hz through the whole stack
(:mod:`server.experiments.pair`) with the proposed link damping, then the
paper's four cases again with the shipped configuration's damping, and puts
the paper's statements (Sec. IV-B) beside the figures this machine produces,
with the achieved loop rates and the machine's load: on 2 shared cores the
achieved rate is part of the result. The prose is in
:mod:`server.experiments.report_text`.
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import time
from pathlib import Path

import msgspec

from agents.errors import IgbtError
from server.experiments import report_text as text
from server.experiments.harness import EmulatorPlacement
from server.experiments.pair import (
    PROPOSED_DAMPING_N_M_S_PER_RAD,
    PairExperimentConfig,
    PairResult,
    run_pair,
    summary_line,
    write_json,
)
from server.experiments.plot import plot_grid, plot_pair

logger = logging.getLogger(__name__)

SUSTAINED_HZ = 250.0
"""A rate this 2-core machine sustains for the whole rig without the agents' deadmen tripping."""
PAPER_CASES: tuple[tuple[str, float], ...] = (("spbt", 1000.0), ("frbt", 1000.0), ("igbt", 1000.0), ("igbt", 100.0))
"""The paper's four cases (Fig. 6 a-d)."""
SUSTAINED_CASES = (("spbt", SUSTAINED_HZ), ("frbt", SUSTAINED_HZ), ("igbt", SUSTAINED_HZ), ("igbt", 100.0))
"""The same comparison at the rate the machine sustains (and 100 Hz)."""
CASES = (*PAPER_CASES, ("spbt", 100.0), ("frbt", 100.0), *SUSTAINED_CASES[:3])
SHIPPED_CASES = SUSTAINED_CASES
CASES_FILE = "experiment-pair-cases.json"
"""Every run of a report (metrics and series), kept in ``--json-dir`` for ``--from-json``."""


class ExperimentReportConfig(msgspec.Struct, frozen=True, kw_only=True):
    out_path: str = "docs/experiment-pair.md"
    image_dir: str = "docs/img"
    json_dir: str | None = None
    """Also keep each run's JSON here (None: not kept)."""
    torque_n_m: float = PairExperimentConfig().torque_n_m
    duration_s: float = PairExperimentConfig().duration_s
    damping_n_m_s_per_rad: float = PROPOSED_DAMPING_N_M_S_PER_RAD
    shipped_physics: bool = True
    """Also run :data:`SHIPPED_CASES` with the base config's own damping."""
    emulators: EmulatorPlacement = "threads"
    from_json: tuple[str, ...] = ()
    """Render from the runs earlier reports kept in these folders (merged, see :func:`merge`)
    instead of running again."""
    attempts: int = 3
    max_held: float = 0.02
    """A run whose agents held in more than this share of samples is repeated (see :func:`run_case`)."""


class CaseRun(msgspec.Struct, frozen=True):
    mode: str
    rate_hz: float
    damping: str
    """"proposed" or "shipped"."""
    result: PairResult | None
    error: str = ""
    wall_s: float = 0.0
    runs_made: int = 1


def _key(mode: str, rate_hz: float, damping: str) -> str:
    rate = f"{rate_hz / 1000:g}khz" if rate_hz >= 1000 else f"{rate_hz:g}hz"
    return f"{mode}-{rate}" + ("-shipped" if damping == "shipped" else "")


def run_case(cfg: ExperimentReportConfig, mode: str, rate: float, damping: str) -> CaseRun:
    """One case; a run in which the agents held (the machine's load tripped a deadman) in more than
    ``max_held`` of its samples is repeated, up to ``attempts`` runs, keeping the least disturbed."""
    t0 = time.monotonic()
    pcfg = PairExperimentConfig(
        mode=mode,
        rate_hz=rate,
        torque_n_m=cfg.torque_n_m,
        duration_s=cfg.duration_s,
        emulators=cfg.emulators,
        damping_n_m_s_per_rad=cfg.damping_n_m_s_per_rad if damping == "proposed" else None,
    )
    best: PairResult | None = None
    error = ""
    made = 0
    for attempt in range(1, cfg.attempts + 1):
        made = attempt
        try:
            result = run_pair(pcfg)
        except IgbtError as exc:
            error = str(exc).splitlines()[0][:300]
            logger.warning("%s at %g Hz (%s damping) failed: %s", mode.upper(), rate, damping, error)
            continue
        print(
            summary_line(result) + (f" [load {result.load_1min:.1f}]" if result.load_1min is not None else ""),
            flush=True,
        )
        if best is None or result.holding_fraction < best.holding_fraction:
            best = result
        if best.holding_fraction <= cfg.max_held:
            break
    if best is not None and cfg.json_dir:
        write_json(best, Path(cfg.json_dir) / f"experiment-pair-{_key(mode, rate, damping)}.json")
    return CaseRun(mode, rate, damping, best, "" if best is not None else error, time.monotonic() - t0, made)


def run_cases(cfg: ExperimentReportConfig) -> list[CaseRun]:
    """Every case, or the runs kept in ``from_json`` by an earlier report."""
    if cfg.from_json:
        return merge(
            [msgspec.json.decode((Path(d) / CASES_FILE).read_bytes(), type=list[CaseRun]) for d in cfg.from_json]
        )
    runs = [run_case(cfg, m, r, "proposed") for m, r in CASES]
    if cfg.shipped_physics:
        runs += [run_case(cfg, m, r, "shipped") for m, r in SHIPPED_CASES]
    if cfg.json_dir:
        path = Path(cfg.json_dir) / CASES_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(msgspec.json.encode(runs))
    return runs


def merge(sets: list[list[CaseRun]]) -> list[CaseRun]:
    """Several reports' runs as one: per case the least disturbed completed run (as within a report),
    counting every run made."""
    out: dict[tuple[str, float, str], CaseRun] = {}
    for runs in sets:
        for c in runs:
            key = (c.mode, c.rate_hz, c.damping)
            old = out.get(key)
            if old is None:
                out[key] = c
                continue
            best = old
            if c.result is not None and (old.result is None or c.result.holding_fraction < old.result.holding_fraction):
                best = c
            out[key] = msgspec.structs.replace(
                best, runs_made=old.runs_made + c.runs_made, wall_s=old.wall_s + c.wall_s
            )
    return list(out.values())


def _rel(path: Path, out: Path) -> str:
    return Path(os.path.relpath(path, out.parent)).as_posix()


def _grid(runs: list[CaseRun], damping: str, cases, path: Path) -> Path | None:
    got = {(c.mode, c.rate_hz): c.result for c in runs if c.damping == damping and c.result is not None}
    results = [got[k] for k in cases if k in got]
    return plot_grid(results, path) if results else None


def main(cfg: ExperimentReportConfig) -> Path:
    out, img = Path(cfg.out_path), Path(cfg.image_dir)
    runs = run_cases(cfg)
    figures = []
    for c in runs:
        if c.result is not None:
            png = plot_pair(c.result, img / f"experiment-pair-{_key(c.mode, c.rate_hz, c.damping)}.png")
            figures.append(f"![{c.mode.upper()} at {c.rate_hz:g} Hz, {c.damping} damping]({_rel(png, out)})")
    grids = [
        (
            _grid(runs, "proposed", PAPER_CASES, img / "experiment-pair-fig6.png"),
            "The paper's four cases side by side (the layout of Fig. 6 a-h), proposed damping",
        ),
        (
            _grid(runs, "proposed", SUSTAINED_CASES, img / "experiment-pair-fig6-sustained.png"),
            f"The same at {SUSTAINED_HZ:g} Hz (a rate this machine sustains) and 100 Hz, proposed damping",
        ),
        (
            _grid(runs, "shipped", SHIPPED_CASES, img / "experiment-pair-fig6-shipped.png"),
            f"At {SUSTAINED_HZ:g} Hz and 100 Hz with the shipped damping (configs/xm430_pair.toml)",
        ),
    ]
    proposed = {(c.mode, c.rate_hz): c for c in runs if c.damping == "proposed"}
    shipped = {(c.mode, c.rate_hz): c for c in runs if c.damping == "shipped"}
    doc = [
        text.header(
            cfg.torque_n_m,
            cfg.duration_s,
            cfg.damping_n_m_s_per_rad,
            runs,
            f"{platform.machine()}, {os.cpu_count()} cores",
        )
    ]
    doc.append("## The paper's findings beside ours\n")
    tables = [
        (
            proposed,
            1000.0,
            f"Proposed link damping ({cfg.damping_n_m_s_per_rad:g} N*m*s/rad), target 1 kHz "
            "and 100 Hz (the paper's rates; see the achieved rates below):",
        ),
        (proposed, SUSTAINED_HZ, f"Proposed link damping, {SUSTAINED_HZ:g} Hz in place of 1 kHz:"),
        (
            proposed,
            100.0,
            "Proposed link damping, all three laws at 100 Hz (the rate this machine sustains for every law):",
        ),
        (shipped, SUSTAINED_HZ, f"Shipped damping (configs/xm430_pair.toml), {SUSTAINED_HZ:g} Hz in place of 1 kHz:"),
    ]
    for cases, hi, title in tables:
        if not cases:
            continue
        doc.append(f"{title}\n")
        doc.append("| the paper says (Sec. IV-B) | we measured | verdict |\n|---|---|---|")
        doc.extend(f"| {a} | {b} | {v} |" for a, b, v in text.findings(cases, hi))
        doc.append("")
    doc.append("## All runs\n")
    doc.extend(text.metrics_table(runs))
    doc.append("\n## Figures\n")
    for grid_png, title in grids:
        if grid_png is not None:
            doc.append(f"{title}:\n\n![{title}]({_rel(grid_png, out)})\n")
    doc.append("Each run on its own:\n")
    doc.extend(f"{f}\n" for f in figures)
    doc.append(text.differences(runs, cfg.damping_n_m_s_per_rad))
    minutes = sum(c.wall_s for c in runs) / 60
    doc.append(text.FOOTER.format(minutes=minutes))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(doc))
    print(f"wrote {out} and {len(figures) + sum(g is not None for g, _ in grids)} figures in {img}")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = ExperimentReportConfig()
    p.add_argument("--out", default=d.out_path, help="markdown file to write")
    p.add_argument("--image-dir", default=d.image_dir, help="folder for the PNG figures")
    p.add_argument("--json-dir", help="also keep each run's JSON (and all runs together) in this folder")
    p.add_argument(
        "--from-json",
        metavar="DIR",
        action="append",
        default=[],
        help="render from the runs an earlier `--json-dir DIR` report kept, without running; "
        "repeatable: per case the least disturbed run of all is shown",
    )
    p.add_argument("--torque", type=float, default=d.torque_n_m, metavar="NM", help="operator's torque [N*m]")
    p.add_argument("--duration", type=float, default=d.duration_s, metavar="S", help="recorded time per run [s]")
    p.add_argument(
        "--damping",
        type=float,
        default=d.damping_n_m_s_per_rad,
        metavar="NMS",
        help="the proposed links' viscous friction [N*m*s/rad]",
    )
    p.add_argument(
        "--no-shipped", action="store_true", help="skip the paper's cases with the shipped configuration's damping"
    )
    p.add_argument(
        "--emulators",
        choices=("threads", "processes"),
        default=d.emulators,
        help="emulated buses in threads of this process or as `igbt emulate` processes",
    )


def config_from_args(args: argparse.Namespace) -> ExperimentReportConfig:
    return ExperimentReportConfig(
        out_path=args.out,
        image_dir=args.image_dir,
        json_dir=args.json_dir,
        torque_n_m=args.torque,
        duration_s=args.duration,
        damping_n_m_s_per_rad=args.damping,
        shipped_physics=not args.no_shipped,
        emulators=args.emulators,
        from_json=tuple(args.from_json),
    )
