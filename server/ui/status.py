"""The status panel: who is alive, how fast each loop runs, latency, errors and rejections.

Everything comes from :class:`server.ui.telemetry.Telemetry`: liveliness tokens
``igbt/<rig>/alive/**`` (alive / lost per process), each agent's
``ArmState`` (achieved loop rate, bus errors, Hardware Error Status decoded per
joint with what to do, hold reason, latched fault, and on a leader the
end-to-end latency from the follower's bus read to the leader's bus write), and
the coordinator's ``CoordinatorStatus`` (command rate, gate-off reasons, faults,
rejected messages). The UI's own rejections are listed too.
"""

from __future__ import annotations

import html

import viser

from agents.config import RigConfig
from agents.dynamixel import hardware_errors
from server.ui.telemetry import Telemetry

OK, BAD, WARN = "#2e9e5b", "#d64545", "#c98a00"
STALE_S = 1.0
"""A state older than this is shown as stale."""


def _badge(text: str, colour: str) -> str:
    return (
        f'<span style="background:{colour};color:white;border-radius:4px;padding:0 6px;'
        f'font-size:0.85em">{html.escape(text)}</span>'
    )


def process_rows(rig: RigConfig, telemetry: Telemetry) -> list[tuple[str, bool]]:
    """(process name, alive) for the rig's processes and any other token seen."""
    alive = telemetry.alive()
    names = [*rig.arms, "coordinator", "ui"]
    names += sorted(n for n in alive if n not in names)
    return [(n, alive.get(n, False)) for n in names]


def arm_lines(rig: RigConfig, telemetry: Telemetry, arm: str) -> list[str]:
    """HTML lines about one arm: rate, latency, bus errors, hold, fault, hardware errors."""
    st = telemetry.state(arm)
    if st is None:
        return [f"<b>{html.escape(arm)}</b>: no state yet"]
    age = telemetry.state_age_s(arm) or 0.0
    parts = [f"<b>{html.escape(arm)}</b> {st.tick_rate_hz:.0f} Hz", f"bus errors {st.bus_errors}"]
    if st.latency_ns >= 0:
        parts.append(f"latency {st.latency_ns / 1e6:.2f} ms")
    if age > STALE_S:
        parts.append(_badge(f"stale {age:.1f} s", BAD))
    if st.holding:
        parts.append(_badge(f"hold: {st.hold_reason or 'holding'}", WARN))
    lines = [" · ".join(parts)]
    if st.fault:
        lines.append(_badge("fault", BAD) + " " + html.escape(st.fault))
    joints = rig.arm(arm).bus.joints
    for j, value in zip(joints, st.hardware_error):
        for f in hardware_errors.faults(j.name, j.dxl_id, int(value)):
            lines.append(_badge(f"{j.name} (ID {j.dxl_id}): {f.name}", BAD) + " " + html.escape(f.fix))
    return lines


def status_html(rig: RigConfig, telemetry: Telemetry) -> str:
    """The whole panel as HTML."""
    procs = " ".join(
        _badge(f"{n} {'alive' if up else 'lost'}", OK if up else BAD) for n, up in process_rows(rig, telemetry)
    )
    out = [f"<div style='line-height:1.7'>{procs}</div>"]
    for arm in rig.arms:
        out.append("<div>" + "<br>".join(arm_lines(rig, telemetry, arm)) + "</div>")
    st = telemetry.status()
    if st is None:
        out.append("<div><b>coordinator</b>: no status yet</div>")
    else:
        lat = ", ".join(f"{a} {ms:.2f} ms" for a, ms in sorted(st.latency_ms.items())) or "n/a"
        line = f"<b>coordinator</b> {st.rate_hz:.0f} cmd/s · {st.mode.upper()} · latency {lat}"
        if st.stopped:
            line += " " + _badge("STOPPED", BAD)
        out.append(f"<div>{line}</div>")
        for p in st.pairs:
            if p.gated_off:
                out.append(f"<div>{_badge(f'{p.name} gated off', WARN)} {html.escape(p.reason)}</div>")
        for f in st.faults:
            out.append(f"<div>{_badge('fault', BAD)} {html.escape(f)}</div>")
        for w in st.warnings:  # the link panel has the figures behind them
            out.append(f"<div>{_badge('link', WARN)} {html.escape(w)}</div>")
    rejected = {**(st.rejected if st is not None else {})}
    for k, v in telemetry.rejected().items():
        rejected[f"ui {k}"] = v
    if rejected:
        items = ", ".join(f"{html.escape(k)}: {v}" for k, v in sorted(rejected.items()))
        out.append(f"<div><b>rejected messages</b>: {items}</div>")
    else:
        out.append("<div><b>rejected messages</b>: none</div>")
    return "<div style='font-size:0.85em'>" + "".join(out) + "</div>"


class StatusPanel:
    """An HTML element refreshed by :meth:`update` (only sent when its text changed)."""

    def __init__(self, server: viser.ViserServer, rig: RigConfig, telemetry: Telemetry) -> None:
        self.rig, self.telemetry = rig, telemetry
        self.html = server.gui.add_html(status_html(rig, telemetry))

    def update(self) -> None:
        text = status_html(self.rig, self.telemetry)
        if text != self.html.content:
            self.html.content = text
