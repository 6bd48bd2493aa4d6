"""The "rig is slowed" banner: shown when an agent's achieved loop rate sags below 90 % of its target.

Every fresh ``ArmState`` carries the agent's achieved loop rate (``tick_rate_hz``); its target is
the arm's ``rate_hz`` in the rig config. When any arm runs below :data:`SAG_FRACTION` of its
target, the page shows one line naming what the UI can see: which arms are slow and by how much,
the machine's load (``os.getloadavg()`` against its cores) and how many pages are open (a page
drawing the 3D view in software WebGL, e.g. headless or without a GPU, costs a core). The banner
clears once every arm has been back above the line for :data:`CLEAR_AFTER_S`.

While the rig is slowed the UI also sends the 3D pose at ``UiOptions.slowed_scene_rate_hz``
only (server/ui/app.py): the page's renderer then idles between poses and the rig gets the core.
"""

from __future__ import annotations

import html
import os
import time
from collections.abc import Callable

import viser

from agents.config import RigConfig
from server.ui.telemetry import Telemetry

SAG_FRACTION = 0.9
"""An agent below this share of its target rate is slowed."""
CLEAR_AFTER_S = 1.0
"""The banner stays this long after the last slow reading (no flicker at the threshold)."""
STALE_S = 1.0
"""A state older than this says nothing about the current rate (the status panel shows it as stale)."""


def slow_arms(rig: RigConfig, telemetry: Telemetry) -> list[tuple[str, float, float]]:
    """(arm, achieved Hz, target Hz) of every arm with a fresh state below the sag line."""
    out = []
    for arm, cfg in rig.arms.items():
        st = telemetry.state(arm)
        age = telemetry.state_age_s(arm)
        if st is None or age is None or age > STALE_S or st.tick_rate_hz <= 0.0:
            continue  # no state, a stale one, or an agent that has not measured its rate yet
        if st.tick_rate_hz < SAG_FRACTION * cfg.rate_hz:
            out.append((arm, float(st.tick_rate_hz), float(cfg.rate_hz)))
    return out


def load_text() -> str:
    """``load 3.1 on 2 cores`` (the 1-minute load average), or empty where the OS has none."""
    try:
        load1 = os.getloadavg()[0]
    except OSError:
        return ""
    cores = os.cpu_count() or 1
    busy = " (the CPU is saturated)" if load1 >= cores else ""
    return f"CPU load {load1:.1f} on {cores} core{'s' if cores != 1 else ''}{busy}"


def banner_text(slow: list[tuple[str, float, float]], load: str, pages: int) -> str:
    """The banner's one line (plain text; :func:`banner_html` styles it)."""
    arms = ", ".join(f"{a} {hz:.0f} Hz of {target:g} Hz ({100 * hz / target:.0f} %)" for a, hz, target in slow)
    causes = [load] if load else []
    if pages:
        causes.append(
            f"{pages} page{'s' if pages != 1 else ''} open (a page drawing the 3D view in software WebGL costs a core)"
        )
    return f"the rig is slowed: {arms}" + ("; " + "; ".join(causes) if causes else "")


def banner_html(text: str) -> str:
    return (
        '<div role="alert" class="igbt-rig-slowed" style="background:#c98a00;color:white;border-radius:4px;'
        f'padding:4px 8px;font-size:0.85em;overflow-wrap:break-word">&#9888; {html.escape(text)}</div>'
    )


class RigHealth:
    """The banner element; :meth:`update` (at the panel rate) shows, refreshes or hides it."""

    def __init__(
        self,
        server: viser.ViserServer,
        rig: RigConfig,
        telemetry: Telemetry,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.server, self.rig, self.telemetry, self.clock = server, rig, telemetry, clock
        self.html = server.gui.add_html("", visible=False)
        self.slowed = False
        """Whether the banner is up."""
        self.text = ""
        self._last_slow = -1e9

    def update(self) -> bool:
        """Read the rates once; whether the rig is (still) slowed."""
        slow = slow_arms(self.rig, self.telemetry)
        now = self.clock()
        if slow:
            self._last_slow = now
            text = banner_text(slow, load_text(), len(self.server.get_clients()))
            if text != self.text:
                self.text = text
                self.html.content = banner_html(text)
            if not self.slowed:
                self.slowed = True
                self.html.visible = True
        elif self.slowed and now - self._last_slow >= CLEAR_AFTER_S:
            self.slowed = False
            self.html.visible = False
            self.text = ""
        return self.slowed
