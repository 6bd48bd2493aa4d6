"""The words of docs/experiment-pair.md, filled in from the runs (see :mod:`server.experiments.report`)."""

from __future__ import annotations

import statistics

from server.experiments.pair import PairResult


def _v(x: float | None, scale: float = 1.0, fmt: str = ".2f", unit: str = "") -> str:
    return "n/a" if x is None else f"{x * scale:{fmt}}{unit}"


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def _verdict(ok: bool | None) -> str:
    return "n/a (a run failed or never reached the obstacle)" if ok is None else ("agrees" if ok else "differs")


def findings(cases: dict, hi: float = 1000.0) -> list[tuple[str, str, str]]:
    """(the paper says, we measured, verdict) rows, the paper's 1 kHz taken at ``hi``; verdict rules
    are stated in the header."""
    r: dict[tuple[str, float], PairResult | None] = {k: c.result for k, c in cases.items()}

    def get(m: str, f: float, attr: str) -> float | None:
        res = r.get((m, f))
        return None if res is None else getattr(res, attr, None)

    s_t, f_t, i_t = (get(m, hi, "time_to_contact_s") for m in ("spbt", "frbt", "igbt"))
    i100_t = get("igbt", 100.0, "time_to_contact_s")
    s_res, f_res, i_res = (get(m, hi, "action_reaction_residual") for m in ("spbt", "frbt", "igbt"))
    f_std, i_std = get("frbt", hi, "contact_current_std_a"), get("igbt", hi, "contact_current_std_a")
    i100_std = get("igbt", 100.0, "contact_current_std_a")
    f_qstd, i_qstd = get("frbt", hi, "contact_position_std_rad"), get("igbt", hi, "contact_position_std_rad")
    i_ov, i100_ov = get("igbt", hi, "leader_overshoot_rad"), get("igbt", 100.0, "leader_overshoot_rad")
    i_pen, i100_pen = get("igbt", hi, "penetration_rad"), get("igbt", 100.0, "penetration_rad")
    slow = _ratio(s_t, i_t)
    # FRBT's oscillation against IGBT's: at least 1.5x the current spread (1 mA floor for a still contact)
    osc = _ratio(f_std, max(i_std, 1e-3)) if f_std is not None and i_std is not None else None
    op = _ratio(i_t, f_t)
    t_same = _ratio(i100_t, i_t)
    k = f"{hi / 1000:g} kHz" if hi >= 1000 else f"{hi:g} Hz"
    s_same = _ratio(max(i100_std, 1e-3), max(i_std, 1e-3)) if i100_std is not None and i_std is not None else None
    rows = [
        (
            "SPBT is slow to reach the obstacle (about 4 s; FRBT about 1 s)",
            f"time to contact SPBT {_v(s_t, unit=' s')}, FRBT {_v(f_t, unit=' s')}, IGBT {_v(i_t, unit=' s')} "
            f"(SPBT / IGBT = {_v(slow, fmt='.1f')}x)",
            _verdict(None if slow is None else slow > 1.5),
        ),
        (
            "SPBT in contact: i_l + i_f nearly zero (action-reaction)",
            f"residual {_v(s_res)}",
            _verdict(None if s_res is None else s_res < 0.3),
        ),
        (
            "FRBT oscillates in contact",
            f"follower current std in contact FRBT {_v(f_std, 1e3, '.0f', ' mA')}, IGBT "
            f"{_v(i_std, 1e3, '.0f', ' mA')}; follower position std FRBT {_v(f_qstd, 1e3, '.1f', ' mrad')}, "
            f"IGBT {_v(i_qstd, 1e3, '.1f', ' mrad')}",
            _verdict(None if osc is None else osc > 1.5),
        ),
        (
            "IGBT's operability is comparable to FRBT's",
            f"IGBT / FRBT time to contact = {_v(op)}",
            _verdict(None if op is None else 0.67 <= op <= 1.5),
        ),
        (
            "IGBT establishes action-reaction in contact, more stable than FRBT",
            f"residual IGBT {_v(i_res)}, FRBT {_v(f_res)}",
            _verdict(None if i_res is None or osc is None else (i_res < 0.3 and osc > 1.5)),
        ),
    ]
    if hi == 100.0:  # the three laws at 100 Hz: there is no faster rate to compare with
        return rows
    return [
        *rows,
        (
            "IGBT at 100 Hz: larger overshoot at contact",
            f"leader overshoot past the obstacle {k} {_v(i_ov, 1000.0, '.0f', ' mrad')}, 100 Hz "
            f"{_v(i100_ov, 1000.0, '.0f', ' mrad')}; follower penetration {_v(i_pen, 1000.0, '.1f')} / "
            f"{_v(i100_pen, 1000.0, '.1f', ' mrad')}",
            _verdict(None if i_ov is None or i100_ov is None else i100_ov >= i_ov),
        ),
        (
            "IGBT at 100 Hz: operability and contact stability nearly unchanged",
            f"time to contact 100 Hz / {k} = {_v(t_same)}; contact current std 100 Hz / {k} = {_v(s_same)}",
            _verdict(None if t_same is None or s_same is None else 0.67 <= t_same <= 1.5 and s_same <= 2.0),
        ),
    ]


def metrics_table(runs) -> list[str]:
    lines = [
        "| law | target [Hz] | damping | achieved [Hz] | load | time to contact [s] | penetration [mrad] "
        "| leader overshoot [mrad] | contact i_f std [mA] | contact q_f std [mrad] | residual "
        "| latency p50 / p99 [ms] | held [%] | runs |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for c in runs:
        r = c.result
        if r is None:
            why = c.error.split(" (")[0].split(";")[0]
            lines.append(
                f"| {c.mode.upper()} | {c.rate_hz:g} | {c.damping} | run failed: {why} |"
                + " |" * 9
                + f" {c.runs_made} |"
            )
            continue
        lines.append(
            f"| {c.mode.upper()} | {c.rate_hz:g} | {c.damping} ({r.damping_n_m_s_per_rad:g}) "
            f"| {_v(r.rate_hz, fmt='.0f')} | {_v(r.load_1min, fmt='.1f')} "
            f"| {_v(r.time_to_contact_s, fmt='.3f')} | {_v(r.penetration_rad, 1e3, '.1f')} "
            f"| {_v(r.leader_overshoot_rad, 1e3, '.0f')} | {_v(r.contact_current_std_a, 1e3, '.1f')} "
            f"| {_v(r.contact_position_std_rad, 1e3, '.2f')} | {_v(r.action_reaction_residual)} "
            f"| {_v(r.leader_latency_ms_p50, fmt='.1f')} / {_v(r.leader_latency_ms_p99, fmt='.1f')} "
            f"| {100 * r.holding_fraction:.1f} | {c.runs_made} |"
        )
    return lines


def header(torque: float, duration: float, damping: float, runs, machine: str) -> str:
    obstacle = next((c.result.obstacle_rad for c in runs if c.result is not None), float("nan"))
    shipped = next(
        (c.result.damping_n_m_s_per_rad for c in runs if c.result is not None and c.damping == "shipped"), None
    )
    return HEADER.format(
        torque=torque,
        duration=duration,
        obstacle=obstacle,
        machine=machine,
        damping=damping,
        shipped="n/a" if shipped is None else f"{shipped:g}",
    )


def differences(runs, damping: float) -> str:
    hi = [c.result.rate_hz for c in runs if c.result is not None and c.rate_hz == 1000.0 and c.result.rate_hz]
    lo = [c.result.rate_hz for c in runs if c.result is not None and c.rate_hz == 100.0 and c.result.rate_hz]
    mid_rate = next((c.rate_hz for c in runs if 100.0 < c.rate_hz < 1000.0), None)
    mid = [c.result.rate_hz for c in runs if c.result is not None and c.rate_hz == mid_rate and c.result.rate_hz]
    held_by: dict[str, int] = {}
    for c in runs:
        if c.result is not None and c.rate_hz == 1000.0:
            for reason, n in c.result.hold_reasons.items():
                held_by[reason] = held_by.get(reason, 0) + n
    top = max(held_by, key=lambda reason: held_by[reason]) if held_by else "none"
    loads = [c.result.load_1min for c in runs if c.result is not None and c.result.load_1min is not None]
    held = [c.result.holding_fraction for c in runs if c.result is not None]
    failed = [f"{c.mode.upper()} {c.rate_hz:g} Hz ({c.damping})" for c in runs if c.result is None]
    return DIFFERENCES.format(
        hi=f"{min(hi):.0f}-{max(hi):.0f}" if hi else "n/a",
        top=top,
        mid_rate="n/a" if mid_rate is None else f"{mid_rate:g}",
        mid=f"{min(mid):.0f}-{max(mid):.0f}" if mid else "n/a",
        lo=f"{min(lo):.0f}-{max(lo):.0f}" if lo else "n/a",
        load=f"{min(loads):.1f}-{max(loads):.1f}" if loads else "n/a",
        held=f"{100 * statistics.median(held):.1f} % (at most {100 * max(held):.1f} %)" if held else "n/a",
        damping=damping,
        failed=("Runs that failed to start or died (each had 3 start-ups): " + ", ".join(failed) + ".")
        if failed
        else "Every run completed.",
    )


HEADER = """\
# The actuator-module experiment through the whole stack

<!-- Generated by `igbt experiment report` from the experiment's own runs; do not edit by hand. -->

`igbt experiment pair` repeats the paper's Section IV-B experiment (Fig. 5-6)
with every part of the product in the loop: the Zenoh router, the coordinator
and both agents run as real `igbt` processes on a free loopback port; each
agent drives its XM430-W350 through the real dynamixel-sdk over a pty; behind
each pty the emulator runs the servo's edge controller at its factory gains
(Position P 800, I 0, D 0) and the link's physics (configs/xm430_pair.toml as
the base rig). The run's rig is the base with both agents' `rate_hz` set, the
coordinator computing on every new state and, unless `--config-damping`, the
links' viscous friction set to the proposed {damping:g} N*m*s/rad (shipped:
{shipped}; see "Damping" below). Gains are never touched.

The run: both arms at rest at 0 rad, engaged; at t = 0 a virtual operator
pushes the leader's link with a constant {torque:g} N*m and keeps pushing for
{duration:g} s; the follower's link meets a one-sided obstacle at {obstacle:g} rad.
Positions and currents are the agents' states as published over Zenoh (what
the coordinator sees); the emulator's ground truth (`sim/world`) is recorded
beside them. Machine: {machine}, shared with every process of the run (and
whatever else ran then: the load column is the 1-minute load average).

Metrics (the `--json` fields, `server/experiments/metrics.py`):
`time_to_contact_s` from the push to the first follower sample within 5 mrad
of the obstacle; `penetration_rad` the largest follower angle past it (encoder
and ground truth); the *settled contact window* is the last half of the contact
phase (contact to the end of the run), without the samples in which an agent
held (shaded in the figures); `contact_current_std_a` the follower
current's standard deviation in that window; `action_reaction_residual` =
mean |i_l + i_f| / mean |i_f| in that window; `rate_hz` the lower of the two
agents' median achieved loop rates; "leader overshoot" the leader's largest
angle past the obstacle in the first 0.5 s of contact; "held" the share of state samples in which
an agent held (deadman, stale commands, mode switch). Verdict rules: "slow" is
more than 1.5x IGBT's time to contact, "comparable" and "nearly unchanged"
within 1.5x (contact current spread within 2x), "oscillates" more than 1.5x
IGBT's contact current spread, "action-reaction" a residual below 0.3. A run in
which the agents held in more than 2 % of the samples is repeated (up to 3
runs) and the least disturbed one is shown ("runs" column).
"""

DIFFERENCES = """
## Where and why our figures differ from the paper's

- **Achieved rate.** The paper's high level ran at a true 1 kHz. Here the
  router, the coordinator, both agents and both emulated buses (each with its
  physics at 2 kHz in Python) share two cores; one bus exchange alone costs
  about 0.5 ms of CPU on each side (docs/performance.md), so two buses at
  1 kHz need more than this machine has, and the agents, always late, keep
  both cores busy. The "1 kHz" runs achieved {hi} Hz, the {mid_rate} Hz runs
  {mid} Hz, the 100 Hz runs {lo} Hz, at a load of {load} (other work shared
  the machine). Agents held in a median {held} of the samples; at "1 kHz"
  the commonest reason was "{top}": states and commands queue behind the
  busy loops until the deadman trips, and each trip frees the leader for a
  moment (the spikes in those figures). So the "1 kHz" rows are not the
  paper's 1 kHz; the {mid_rate} Hz rows are the comparison at a rate the
  machine sustains.
- **Damping.** With the shipped link friction (0.02 N*m*s/rad) each emulated
  servo's P-only position loop (factory D gain 0) has a damping ratio of about
  0.1, and a few milliseconds of loop delay turn the coupling between the two
  arms into a 30-40 Hz limit cycle in every law (see the shipped-damping
  figures): a delayed position coupling of stiffness K adds a negative damping
  of about K sin(wT)/w, 0.06 N*m*s/rad here. Real XM430-W350s are damped by
  their 353.5:1 gearbox and by back-EMF that the current loop does not fully
  cancel (voltage-driven, the motor's own damping is stall torque / no-load
  speed = 4.1 / 4.8 = 0.85 N*m*s/rad). With {damping:g} N*m*s/rad, about a
  seventh of that, the emulated pair behaves as the paper describes at the
  rates this machine sustains (the 250 Hz and 100 Hz tables); at a target of
  1 kHz the load disturbs every law.
  **Proposal for configs/xm430_pair.toml**: `viscous_n_m_s_per_rad = {damping:g}`
  for both links (the lead owns that file).
- **Verdict rules.** "Oscillates" is judged on the follower's current spread
  alone; the follower's position spread (its own column) often shows FRBT's
  oscillation more plainly than the current does. Each row is one run (the
  least disturbed of those made), so single figures move by tens of percent
  from one report to the next on this loaded machine.
- **Obstacle and operator.** The paper's obstacle is a physical block and its
  operator a human hand, which adds its own damping and compliance; ours are
  a penalty contact (500 N*m/rad) and a constant torque, so the time to
  contact scales with the chosen torque and the contact has no hand in it.
- {failed}
"""

FOOTER = """
## Running it

    igbt experiment pair --mode igbt --rate 100 --json igbt.json --plot igbt.png
    igbt experiment pair --mode frbt --rate 1000 --torque 0.2 --obstacle 0.6 --duration 8
    igbt experiment pair --mode spbt --rate 250 --config-damping     # the shipped link friction
    igbt experiment report --json-dir runs/    # this page; the runs took {minutes:.1f} minutes
    igbt experiment report --from-json runs/ --from-json more/   # re-render kept runs (least disturbed per case)

The JSON has, at its top level, `mode`, `target_rate_hz`, the metrics above,
`rate_hz`, the hold counts by reason, and the series (`series`: t_s,
q_leader_rad, q_follower_rad, i_leader_a, i_follower_a, held; `world`: the
emulators' ground truth).
"""
