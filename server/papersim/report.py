"""Regenerate docs/paper-reproduction.md (and its figures) from papersim's own output.

Runs the simulation for each discretisation of ``C = Kd s + Kp`` and puts the
paper's statements (Sec. IV-A) beside the figures this code produces.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import msgspec

from server.papersim.metrics import RunMetrics, compute_metrics
from server.papersim.plot import plot_traces
from server.papersim.sim import PaperSimParams, simulate


class Variant(msgspec.Struct, frozen=True):
    key: str
    label: str
    params: PaperSimParams


VARIANTS: tuple[Variant, ...] = (
    Variant("measurement", "derivative on the measurement, unfiltered (default)", PaperSimParams()),
    Variant(
        "measurement-lpf100",
        "derivative on the measurement, 100 Hz low-pass",
        PaperSimParams(derivative_filter_hz=100.0),
    ),
    Variant("error", "derivative on the error, unfiltered", PaperSimParams(derivative_on="error")),
    Variant(
        "error-lpf500",
        "derivative on the error, 500 Hz low-pass",
        PaperSimParams(derivative_on="error", derivative_filter_hz=500.0),
    ),
    Variant(
        "measurement-delay1",
        "derivative on the measurement, one F1 tick of transport delay",
        PaperSimParams(delay_ticks=1),
    ),
)


class PaperReportConfig(msgspec.Struct, frozen=True):
    out_path: str = "docs/paper-reproduction.md"
    image_dir: str = "docs/img"


def _by(runs: list[RunMetrics], method: str, f1: float) -> RunMetrics:
    return next(r for r in runs if r.method == method and r.f1_hz == f1)


def _pct(new: float, old: float) -> str:
    if not (math.isfinite(new) and math.isfinite(old)) or old == 0:
        return "n/a (diverged)"
    return f"{100.0 * (new - old) / abs(old):+.1f} %"


def _fmt(x: float, scale: float = 1.0, digits: int = 3) -> str:
    return "diverged" if not math.isfinite(x) else f"{x * scale:.{digits}f}"


def comparison_rows(runs: list[RunMetrics], settled: list[RunMetrics]) -> list[tuple[str, str]]:
    """(paper's statement, what this variant gives) pairs."""
    hi, lo = 1000.0, 100.0
    s_hi, s_lo = _by(runs, "spbt", hi), _by(runs, "spbt", lo)
    f_hi, f_lo = _by(runs, "frbt", hi), _by(runs, "frbt", lo)
    i_hi, i_lo = _by(runs, "igbt", hi), _by(runs, "igbt", lo)

    def same(a: RunMetrics, b: RunMetrics) -> str:
        if not (math.isfinite(a.free_speed_rad_s) and math.isfinite(b.free_speed_rad_s)) or a.diverged or b.diverged:
            return "n/a (a run diverged)"
        return f"{100 * abs(a.free_speed_rad_s - b.free_speed_rad_s) / abs(a.free_speed_rad_s):.2f} % apart"

    settled_err = ", ".join(
        f"{m.upper()} {f:g} Hz {_fmt(_by(settled, m, f).contact_error_rad, 1e3)} mrad"
        for m in ("spbt", "igbt")
        for f in (hi, lo)
    )
    return [
        (
            "SPBT's free-motion speed drops about 84 % from 1 kHz to 100 Hz",
            _pct(s_lo.free_speed_rad_s, s_hi.free_speed_rad_s),
        ),
        ("FRBT speeds up about 12 % from 1 kHz to 100 Hz", _pct(f_lo.free_speed_rad_s, f_hi.free_speed_rad_s)),
        ("IGBT speeds up about 12 % from 1 kHz to 100 Hz", _pct(i_lo.free_speed_rad_s, i_hi.free_speed_rad_s)),
        ("FRBT and IGBT have the same free-motion response", f"1 kHz: {same(f_hi, i_hi)}; 100 Hz: {same(f_lo, i_lo)}"),
        (
            "FRBT bounces at contact (IGBT does not)",
            f"rebound FRBT {_fmt(f_hi.rebound_rad, 1e3, 1)} / {_fmt(f_lo.rebound_rad, 1e3, 1)} mrad, "
            f"IGBT {_fmt(i_hi.rebound_rad, 1e3, 1)} / {_fmt(i_lo.rebound_rad, 1e3, 1)} mrad (1 kHz / 100 Hz)",
        ),
        (
            "SPBT and IGBT settle at a 1 mrad position error",
            f"after 2 s: SPBT {_fmt(s_hi.contact_error_rad, 1e3)} / {_fmt(s_lo.contact_error_rad, 1e3)}, "
            f"IGBT {_fmt(i_hi.contact_error_rad, 1e3)} / {_fmt(i_lo.contact_error_rad, 1e3)} mrad; "
            f"after 5 s: {settled_err}",
        ),
    ]


def metrics_table(runs: list[RunMetrics]) -> list[str]:
    lines = [
        "| method | F1 [Hz] | free speed [rad/s] | contact error [mrad] | rebound [mrad] "
        "| penetration [mrad] | diverged |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for r in runs:
        lines.append(
            f"| {r.method.upper()} | {r.f1_hz:g} | {_fmt(r.free_speed_rad_s, 1, 4)} "
            f"| {_fmt(r.contact_error_rad, 1e3)} | {_fmt(r.rebound_rad, 1e3, 2)} "
            f"| {_fmt(r.penetration_rad, 1e3, 4)} | {'yes' if r.diverged else 'no'} |"
        )
    return lines


def main(config: PaperReportConfig) -> Path:
    out = Path(config.out_path)
    img_dir = Path(config.image_dir)
    sections: list[str] = []
    for v in VARIANTS:
        traces = simulate(v.params)
        runs = [compute_metrics(t, v.params.contact_time_s) for t in traces]
        long = msgspec.structs.replace(v.params, duration_s=5.0)
        settled = [compute_metrics(t, long.contact_time_s) for t in simulate(long)]
        png = plot_traces(traces, img_dir / f"papersim-{v.key}.png", v.params.contact_time_s, title=v.label)
        rel = Path(os.path.relpath(png, out.parent))
        if v.key == VARIANTS[0].key:
            default_runs, default_settled = runs, settled
        sections.append(f"### {v.label}\n")
        sections.append(
            f"`igbt papersim --derivative {v.params.derivative_on}"
            + (f" --derivative-filter-hz {v.params.derivative_filter_hz:g}" if v.params.derivative_filter_hz else "")
            + (f" --delay-ticks {v.params.delay_ticks}" if v.params.delay_ticks else "")
            + "`\n"
        )
        sections.append("| the paper says | this variant gives |\n|---|---|")
        sections.extend(f"| {a} | {b} |" for a, b in comparison_rows(runs, settled))
        sections.append("")
        sections.extend(metrics_table(runs))
        sections.append(f"\n![{v.label}]({rel.as_posix()})\n")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(_header(default_runs, default_settled) + "\n".join(sections) + _FOOTER)
    print(f"wrote {out} and {len(VARIANTS)} figures in {img_dir}")
    return out


def _header(runs: list[RunMetrics], settled: list[RunMetrics]) -> str:
    """The explanatory text, with the default variant's figures filled in."""
    s_hi, s_lo = _by(runs, "spbt", 1000.0), _by(runs, "spbt", 100.0)
    i_hi, i_lo = _by(runs, "igbt", 1000.0), _by(runs, "igbt", 100.0)
    f_hi = _by(runs, "frbt", 1000.0)
    traces_lag = _by(runs, "frbt", 1000.0)
    return _HEADER.format(
        spbt_drop=_pct(s_lo.free_speed_rad_s, s_hi.free_speed_rad_s),
        igbt_err_2s=f"{_fmt(i_hi.contact_error_rad, 1e3, 2)} / {_fmt(i_lo.contact_error_rad, 1e3, 2)}",
        igbt_err_5s=f"{_fmt(_by(settled, 'igbt', 1000.0).contact_error_rad, 1e3, 3)} / "
        f"{_fmt(_by(settled, 'igbt', 100.0).contact_error_rad, 1e3, 3)}",
        frbt_rebound=_fmt(f_hi.rebound_rad, 1e3, 0),
        frbt_lag=_fmt(traces_lag.free_motion_lag_rad, 1e3, 0),
        igbt_speedup=_pct(i_lo.free_speed_rad_s, i_hi.free_speed_rad_s),
    )


_HEADER = """\
# Reproducing the paper's numerical simulation

<!-- Generated by `igbt paper-report` from the simulation's own output; do not edit by hand. -->

`igbt papersim` reproduces Section IV-A of Kanai et al.: two identical motors
`P = 1/(J s^2 + D s)` with edge controllers `C = Kd s + Kp` at F2 = 10 kHz,
coupled by a high level at F1 = 1 kHz or 100 Hz whose commands are held by
zero-order hold; a step `f_l = 0.01 N*m` on the leader from t = 0 and a wall of
stiffness `K_env = 1e4 N*m/rad` for the follower from t = 1 s (Table I). The
edge controllers and plants are the same models the Dynamixel emulator runs
(`agents/sim/edge.py`, `agents/sim/plant.py`), and the high level is the
product's own control law (`server/control/laws.py`).

Metrics (the `--json` fields): `free_speed_rad_s` = y_f(1 s) / 1 s;
`contact_error_rad` = mean of y_l - y_f over the last 10 % of the run;
`rebound_rad` = largest drop of y_f below its value at contact;
`penetration_rad` = largest y_f - y_env; `diverged` = a state left +-1000 rad.

## The discretisation of C decides the figures

The paper writes `C = Kd s + Kp` but not how its derivative was discretised.
With the reference held by zero-order hold, the choice matters a great deal:

- **Derivative on the error** (`--derivative error`): every F1 tick steps the
  reference, and the derivative turns the step into a one-sample kick of area
  `Kd * step`. In free motion that kick is a velocity feed-forward of the other
  arm, so SPBT has no damping to ground and its speed is set by the loop delay,
  `v ~ f_l / (2 D + c Kp T)`: this is the variant that reproduces SPBT's 84 %
  drop. But the kick decays with `J / Kd = 0.5 ms`, and at F1 = 1 kHz about 10 %
  of it is still in the follower's current when the next tick samples it; FRBT
  feeds that sample straight into the leader (`u_l = -u_f`), the loop gain
  exceeds one and FRBT diverges at 1 kHz. IGBT's gate samples the same current
  and becomes erratic at 1 kHz (slow free motion).
- **Derivative on the measurement** (`--derivative measurement`, the default):
  `u = Kp (r - y) - Kd dy/dt`. No kicks, every variant is stable at Table I, and
  FRBT and IGBT behave as the paper describes in free motion and contact. The
  price is that `Kd` now damps each arm to ground, so SPBT's free motion is
  limited to about `f_l / (2 (D + Kd))` = 2.5 mrad/s at both rates: SPBT is
  "much slower" as in the paper, but its 84 % drop with F1 does not appear.
- A first-order low-pass on the derivative changes the numbers but not these
  conclusions; one tick of transport delay (`--delay-ticks 1`) makes FRBT's
  rebound larger still.

**Defaults and why.** The defaults differentiate the measurement, unfiltered,
with no transport delay: it is the only choice here that is stable for all three
methods at both rates with Table I's gains, and it is what Dynamixel firmware's
position loop does in spirit (its D term acts on the motion, not on goal steps).

**Where we differ from the paper.** With the default discretisation SPBT does
not show the 84 % drop from 1 kHz to 100 Hz ({spbt_drop}; the error-derivative
variant does); our IGBT contact error is still settling at 2 s
({igbt_err_2s} mrad at 1 kHz / 100 Hz) and reaches the paper's 1 mrad
(`f_l / Kp`) by 5 s ({igbt_err_5s} mrad); FRBT's rebound
({frbt_rebound} mrad) is much larger than Fig. 4 suggests, because in free
motion the follower's own D term makes it lag the leader by about
{frbt_lag} mrad, and at contact that lag comes back to the leader as a current
of about `Kp * lag`, far above `f_l`. The FRBT/IGBT speed change from 1 kHz to
100 Hz is {igbt_speedup} against the paper's +12 %.

## Figures per discretisation

"""

_FOOTER = """
Regenerate with `igbt paper-report` (about 20 s on 2 cores).
With a one-way delay between the arms, see [delay.md](delay.md) (`igbt papersim --stability-map`).
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default=PaperReportConfig().out_path, help="markdown file to write")
    p.add_argument("--image-dir", default=PaperReportConfig().image_dir, help="folder for the PNG figures")


def run(args: argparse.Namespace) -> int:
    main(PaperReportConfig(out_path=args.out, image_dir=args.image_dir))
    return 0
