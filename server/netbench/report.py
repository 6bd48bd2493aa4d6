"""What ``igbt netbench`` measured, as a table, a verdict on the goals and a plot (no I/O but files).

A :class:`MatrixCell` is one window of the matrix (one transport, one impairment); a :class:`CutResult`
is one pulled cable. :func:`markdown` renders both as the section that docs/multi-host.md holds
between the ``netbench`` markers (:func:`replace_section` puts it there).
"""

from __future__ import annotations

import math
from pathlib import Path

import msgspec

BEGIN, END = "<!-- netbench:begin -->", "<!-- netbench:end -->"
"""The markers of the default section; a named one is ``<!-- netbench:NAME:begin -->`` (:func:`markers`)."""


def markers(section: str = "") -> tuple[str, str]:
    """The begin and end markers of a doc's section ``section`` ("" = the default one)."""
    if not section:
        return BEGIN, END
    if not section.replace("-", "").replace("_", "").isalnum():
        raise ValueError(f"section name {section!r}: use letters, digits, - and _")
    return f"<!-- netbench:{section}:begin -->", f"<!-- netbench:{section}:end -->"


TRANSPORTS = {
    "auto": "TCP + UDP samples",
    "off": "TCP only",
    "udp": "UDP only",
}
"""The transports of server/netbench/rig.py and how the table names them."""


class MatrixCell(msgspec.Struct, kw_only=True):
    """One window: a transport, an impairment on every direction of both arms' links, the figures."""

    transport: str
    delay_ms: float
    jitter_ms: float
    loss: float
    window_s: float
    holds_per_min: float
    held_fraction: float
    longest_hold_ms: float
    hold_reasons: dict[str, int]
    latency_p50_ms: float
    latency_p99_ms: float
    tracking_rms_rad: float
    """Follower minus leader (ground truth), RMS, after removing the best time lag."""
    lag_ms: float
    rate_hz: float
    """States the follower's agent published per second (its loop rate)."""
    dropped_packets: int


class CutResult(msgspec.Struct, kw_only=True):
    """The follower's cable pulled for ``down_s``: when it held, and when teleop resumed."""

    transport: str
    down_s: float
    follower_hold_ms: float | None
    deadman_trip_ms: float | None
    coordinator_gate_off_ms: float | None
    resumed_after_replug_ms: float | None


class Run(msgspec.Struct, kw_only=True):
    """A whole ``igbt netbench`` run: its settings, cells and cuts."""

    rig: str
    rate_hz: float
    deadman_ms: float
    stale_ms: float
    command: str
    load: str
    started: str
    duration_s: float
    cells: list[MatrixCell] = []
    cuts: list[CutResult] = []


def cell_from(transport: str, delay_ms: float, jitter_ms: float, loss: float, figures: dict) -> MatrixCell:
    """A :class:`MatrixCell` from server/netbench/rig.py's ``measure`` figures."""
    window_s = float(figures["window_s"])
    return MatrixCell(
        transport=transport,
        delay_ms=delay_ms,
        jitter_ms=jitter_ms,
        loss=loss,
        window_s=window_s,
        holds_per_min=figures["follower_holds"] * 60.0 / window_s,
        held_fraction=figures["follower_held_ms"] / (window_s * 1e3),
        longest_hold_ms=float(figures["follower_longest_hold_ms"]),
        hold_reasons=dict(figures["follower_hold_reasons"]),
        latency_p50_ms=float(figures["latency_p50_ms"]),
        latency_p99_ms=float(figures["latency_p99_ms"]),
        tracking_rms_rad=float(figures["rms_after_lag_rad"]),
        lag_ms=float(figures["lag_ms"]),
        rate_hz=figures["follower_states"] / window_s,
        dropped_packets=int(figures["dropped_packets"]),
    )


def _ms(value: float | None) -> str:
    return "—" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.0f} ms"


def _latency(c: MatrixCell) -> str:
    if math.isnan(c.latency_p50_ms):
        return "— (no command applied)"
    return f"{c.latency_p50_ms:.1f} / {c.latency_p99_ms:.1f} ms"


def goals(run: Run) -> list[tuple[str, bool, str]]:
    """Each goal of issue 16 part 3 that the run can judge: (goal, met, what was measured)."""
    out: list[tuple[str, bool, str]] = []
    for c in run.cells:
        if c.delay_ms == 10.0 and abs(c.loss - 0.05) < 1e-9:
            name = TRANSPORTS.get(c.transport, c.transport)
            out.append(
                (
                    f"{name}, 10 ms and 5 % loss: follower held at most 1 % of the time",
                    c.held_fraction <= 0.01,
                    f"{c.held_fraction * 100:.1f} %",
                )
            )
            out.append(
                (
                    f"{name}, 10 ms and 5 % loss: no hold longer than two deadman periods ({2 * run.deadman_ms:g} ms)",
                    c.longest_hold_ms <= 2 * run.deadman_ms,
                    f"longest {c.longest_hold_ms:.0f} ms",
                )
            )
    for c in run.cells:
        if c.loss == 0.0 and c.delay_ms > 0:
            limit = 2 * c.delay_ms + 2.0
            out.append(
                (
                    f"{TRANSPORTS.get(c.transport, c.transport)}, {c.delay_ms:g} ms: latency p50 at most "
                    f"2 x one-way + 2 ms ({limit:g} ms)",
                    c.latency_p50_ms <= limit,
                    f"p50 {c.latency_p50_ms:.1f} ms",
                )
            )
    for cut in run.cuts:
        name = TRANSPORTS.get(cut.transport, cut.transport)
        held = cut.follower_hold_ms is not None and cut.follower_hold_ms <= run.deadman_ms * 1.5
        out.append(
            (
                f"{name}, cut link: the follower holds within the deadman (x 1.5: one tick and the probe's sampling)",
                held,
                f"held after {_ms(cut.follower_hold_ms)}",
            )
        )
        back = cut.resumed_after_replug_ms is not None and cut.resumed_after_replug_ms <= 1000.0
        out.append(
            (
                f"{name}, cut link: teleop resumes within 1 s of the link coming back",
                back,
                f"resumed after {_ms(cut.resumed_after_replug_ms)}",
            )
        )
    return out


def markdown(run: Run, plot_name: str | None = None, section: str = "") -> str:
    """The section docs/multi-host.md holds between the netbench markers."""
    begin, end = markers(section)
    lines = [
        begin,
        f"Generated by `{run.command}` on {run.started} ({run.duration_s / 60:.0f} min; load average {run.load}).",
        f"Rig {run.rig} at {run.rate_hz:g} Hz, deadman {run.deadman_ms:g} ms, stale {run.stale_ms:g} ms. The delay,",
        "jitter and loss apply to every direction of both arms' links, so a state from the follower",
        "to the leader crosses two impaired links (follower -> router -> leader).",
        "",
        "| transport | one-way delay | loss | holds / min | held | longest hold | latency p50 / p99 "
        "| tracking RMS (lag) | rate | hold reasons |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in run.cells:
        delay = f"{c.delay_ms:g} ms" + (f" ±{c.jitter_ms:g}" if c.jitter_ms else "")
        reasons = ", ".join(f"{n} {k}" for k, n in sorted(c.hold_reasons.items(), key=lambda kv: -kv[1])) or "—"
        lines.append(
            f"| {TRANSPORTS.get(c.transport, c.transport)} | {delay} | {c.loss * 100:g} % | {c.holds_per_min:.0f} "
            f"| {c.held_fraction * 100:.1f} % | {c.longest_hold_ms:.0f} ms | {_latency(c)} "
            f"| {c.tracking_rms_rad * 1e3:.1f} mrad ({c.lag_ms:.0f} ms) "
            f"| {c.rate_hz:.0f} Hz | {reasons} |"
        )
    if run.cuts:
        lines += [
            "",
            "A cut link (the follower's cable pulled, every packet dropped both ways, then plugged back):",
            "",
            "| transport | down | follower holds after | deadman trips after | coordinator gates off after "
            "| teleop resumes after re-plug |",
            "|---|---|---|---|---|---|",
        ]
        for cut in run.cuts:
            lines.append(
                f"| {TRANSPORTS.get(cut.transport, cut.transport)} | {cut.down_s:g} s | {_ms(cut.follower_hold_ms)} "
                f"| {_ms(cut.deadman_trip_ms)} | {_ms(cut.coordinator_gate_off_ms)} "
                f"| {_ms(cut.resumed_after_replug_ms)} |"
            )
    verdicts = goals(run)
    if verdicts:
        lines += ["", "Goals (issue 16), as measured in this run:", ""]
        lines += [f"- {'met' if ok else '**not met**'}: {goal} — {seen}" for goal, ok, seen in verdicts]
    if plot_name:
        lines += ["", f"![netbench: holds and latency by delay and loss]({plot_name})"]
    lines.append(end)
    return "\n".join(lines) + "\n"


def replace_section(doc: Path, section: str, name: str = "") -> None:
    """Put ``section`` between the netbench markers ``name`` of ``doc`` (appended when it has none)."""
    begin, end = markers(name)
    text = doc.read_text() if doc.exists() else ""
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        tail = rest.split(end, 1)[1].lstrip("\n")
        text = head + section + tail
    else:
        text = text.rstrip("\n") + "\n\n" + section
    doc.write_text(text)


def plot(run: Run, path: Path) -> None:
    """Holds per minute and latency p50 by delay, one line per loss and transport."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_h, ax_l) = plt.subplots(1, 2, figsize=(11, 4))
    styles = {"auto": "-", "off": "--", "udp": "-."}
    for transport in sorted({c.transport for c in run.cells}):
        for loss in sorted({c.loss for c in run.cells}):
            cells = sorted(
                (c for c in run.cells if c.transport == transport and c.loss == loss), key=lambda c: c.delay_ms
            )
            if not cells:
                continue
            label = f"{TRANSPORTS.get(transport, transport)}, {loss * 100:g} % loss"
            d = [c.delay_ms for c in cells]
            style = styles.get(transport, ":")
            ax_h.plot(d, [c.held_fraction * 100 for c in cells], style, marker="o", label=label)
            ax_l.plot(d, [c.latency_p50_ms for c in cells], style, marker="o", label=label)
    delays = sorted({c.delay_ms for c in run.cells})
    ax_l.plot(delays, [2 * x + 2 for x in delays], "k:", label="goal: 2 x delay + 2 ms")
    ax_h.set(xlabel="one-way delay per link (ms)", ylabel="follower held (% of time)", title="holds")
    ax_l.set(xlabel="one-way delay per link (ms)", ylabel="latency p50 (ms)", title="follower read -> leader write")
    for ax in (ax_h, ax_l):
        ax.grid(alpha=0.3)
    ax_l.legend(fontsize=7)
    fig.suptitle(f"igbt netbench: {run.rig} at {run.rate_hz:g} Hz, deadman {run.deadman_ms:g} ms")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
