"""The link panel: how each process reaches the rig, and what the network does to it.

From the coordinator's status (``CoordinatorStatus.links``, ``delay_ms``, ``warnings``;
server/link_monitor.py): per process, which protocol its samples and its requests travel on,
the round trip of its clock exchange with the coordinator, its clock's offset from rig time, the
share of its states lost on the way and its holds per minute; per pair, the one-way delay the
coordinator measured and shapes IGBT's gate with; and the warnings (a delay outside the law's
safe envelope, a deadman too short for the link), which the status panel repeats.
"""

from __future__ import annotations

import html
import time

import viser

from agents import messages as wire
from agents.config import RigConfig
from server.ui.status import BAD, OK, WARN, _badge
from server.ui.telemetry import Telemetry

LOSS_WARN = 0.02
"""A loss above this is shown in orange."""
HOLDS_WARN_PER_MIN = 6.0


def _ms(value: float) -> str:
    if value < 0:
        return "—"
    return f"{value:.1f} ms" if value < 100 else f"{value:.0f} ms"


def _offset(value_ms: float) -> str:
    if abs(value_ms) >= 1000:
        return f"{value_ms / 1e3:+.2f} s"
    return f"{value_ms:+.1f} ms"


def _row(name: str, link: wire.LinkStatus) -> str:
    loss = f"{link.loss * 100:.1f} %"
    if link.loss > LOSS_WARN:
        loss = _badge(loss, WARN)
    holds = f"{link.holds_per_min:.0f}"
    if link.holds_per_min > HOLDS_WARN_PER_MIN:
        holds = _badge(holds, WARN)
    path = html.escape(link.samples or "?") + (f" / {html.escape(link.requests)}" if link.requests else "")
    cells = [f"<b>{html.escape(name)}</b>", path, _ms(link.rtt_ms), _offset(link.clock_offset_ms), loss, holds]
    return "<tr>" + "".join(f"<td style='padding:0 6px'>{c}</td>" for c in cells) + "</tr>"


def link_html(rig: RigConfig, telemetry: Telemetry) -> str:
    """The whole panel as HTML."""
    st = telemetry.status()
    if st is None:
        return "<div style='font-size:0.85em'>no coordinator status yet</div>"
    head = "".join(
        f"<th style='text-align:left;padding:0 6px'>{h}</th>"
        for h in ("process", "samples / requests", "round trip", "clock", "loss", "holds/min")
    )
    names = [n for n in ("coordinator", *rig.arms) if n in st.links]
    rows = "".join(_row(n, st.links[n]) for n in names)
    out = [f"<table style='border-collapse:collapse'><tr>{head}</tr>{rows}</table>"]
    for pair, delay in sorted(st.delay_ms.items()):
        shaped = " (IGBT gate shaped for it)" if delay > 0 and st.mode == "igbt" else ""
        text = f"{delay:.1f} ms one-way{shaped}" if delay > 0 else "below the compensation threshold"
        out.append(f"<div><b>{html.escape(pair)}</b> delay: {html.escape(text)}</div>")
    for w in st.warnings:
        out.append(f"<div>{_badge('link', WARN)} {html.escape(w)}</div>")
    if not st.warnings:
        out.append(f"<div>{_badge('link ok', OK)}</div>")
    if any(n not in st.links for n in rig.arms):
        missing = ", ".join(a for a in rig.arms if a not in st.links)
        out.append(f"<div>{_badge('no state yet', BAD)} {html.escape(missing)}</div>")
    return "<div style='font-size:0.85em;line-height:1.6'>" + "".join(out) + "</div>"


REFRESH_S = 1.0
"""The figures change with every status; the page gets them at most once a second (each update is
a websocket message and a re-render that a software-rendered page on a loaded machine pays for)."""


class LinkPanel:
    """An HTML element refreshed by :meth:`update`: at most every REFRESH_S, only when its text changed."""

    def __init__(self, server: viser.ViserServer, rig: RigConfig, telemetry: Telemetry) -> None:
        self.rig, self.telemetry = rig, telemetry
        self.html = server.gui.add_html(link_html(rig, telemetry))
        self._at_s = time.monotonic()

    def update(self) -> None:
        now = time.monotonic()
        if now - self._at_s < REFRESH_S:
            return
        self._at_s = now
        text = link_html(self.rig, self.telemetry)
        if text != self.html.content:
            self.html.content = text
