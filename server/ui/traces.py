"""Live traces of one joint (uPlot): currents against the IGBT gate, and both positions.

For the selected joint of a pair, over the last 10 s (0 = now):

- the gate ``+-|alpha (i_f - i_ff)|`` as a green band (left axis, A): in IGBT
  the leader's current cannot leave it;
- the leader's current ``i_l`` (blue) and the follower's current minus the
  gravity feedforward ``i_f - i_ff`` (orange) (left axis, A);
- the leader's and the follower's positions (dashed, right axis, rad).
"""

from __future__ import annotations

import numpy as np
import viser
import viser.uplot as vu

from agents.config import RigConfig
from server.ui.telemetry import Telemetry

BLUE, ORANGE, GREEN = "#3b78e6", "#f58c28", "#2e9e5b"


def data_series() -> tuple[vu.Series, ...]:
    """The gate band, both currents and both positions (after the x series), for every trace chart."""
    return (
        vu.Series(label="gate +", stroke=GREEN, width=1, scale="A"),
        vu.Series(label="gate -", stroke=GREEN, width=1, scale="A"),
        vu.Series(label="leader i_l", stroke=BLUE, width=2, scale="A"),
        vu.Series(label="follower i_f - i_ff", stroke=ORANGE, width=2, scale="A"),
        vu.Series(label="leader q", stroke=BLUE, width=1.5, dash=(6, 4), scale="rad"),
        vu.Series(label="follower q", stroke=ORANGE, width=1.5, dash=(6, 4), scale="rad"),
    )


SERIES_LABELS = (
    "time (s)",
    "gate + (A)",
    "gate - (A)",
    "leader current (A)",
    "follower current - ff (A)",
    "leader position (rad)",
    "follower position (rad)",
)


def joint_choices(rig: RigConfig) -> dict[str, tuple[str, int]]:
    """Dropdown label -> (pair name, joint index)."""
    out = {}
    for pair in rig.pairs:
        for k, j in enumerate(rig.arm(pair.leader).joint_names):
            label = j if len(rig.pairs) == 1 else f"{pair.name}: {j}"
            out[label] = (pair.name, k)
    return out


def trace_arrays(telemetry: Telemetry, pair: str, joint: int) -> tuple[np.ndarray, ...]:
    """The uPlot data tuple (x first) for one joint: see :data:`SERIES_LABELS`."""
    t, v = telemetry.snapshot(pair, joint)
    if t.size == 0:
        t = np.zeros(1)
        v = {
            k: np.zeros(1)
            for k in (
                "gate_a",
                "leader_current_a",
                "follower_current_a",
                "feedforward_a",
                "leader_q_rad",
                "follower_q_rad",
            )
        }
    x = t - t[-1]
    gate = np.abs(v["gate_a"])
    return (
        x,
        gate,
        -gate,
        v["leader_current_a"],
        v["follower_current_a"] - v["feedforward_a"],
        v["leader_q_rad"],
        v["follower_q_rad"],
    )


def _soft_range(half: float) -> dict:
    """uPlot range config: auto-ranged, but never narrower than +-``half`` (all-zero traces stay readable)."""
    return {"min": {"soft": -half, "mode": 1, "pad": 0.1}, "max": {"soft": half, "mode": 1, "pad": 0.1}}


class TracePanel:
    """A joint dropdown and the uPlot chart; :meth:`update` pushes the newest window."""

    def __init__(self, server: viser.ViserServer, rig: RigConfig, telemetry: Telemetry) -> None:
        self.telemetry = telemetry
        self.choices = joint_choices(rig)
        labels = tuple(self.choices)
        self.joint = server.gui.add_dropdown(
            "Joint", labels, initial_value=labels[0], hint="which joint the traces show"
        )
        series = (vu.Series(label=SERIES_LABELS[0]), *data_series())
        axes = (
            vu.Axis(label="time (s)", side=2),
            vu.Axis(label="current (A)", scale="A", side=3),
            vu.Axis(label="position (rad)", scale="rad", side=1, grid={"show": False}),
        )
        window_s = max(buf.window_s for buf in telemetry.traces.values())
        self.plot = server.gui.add_uplot(
            data=trace_arrays(telemetry, *self.choices[labels[0]]),
            series=series,
            bands=(vu.Band(series=(1, 2), fill="rgba(46, 158, 91, 0.15)"),),
            scales={
                "x": vu.Scale(time=False, auto=False, range=(-window_s, 0.0)),
                "A": {"auto": True, "range": _soft_range(0.1)},
                "rad": {"auto": True, "range": _soft_range(0.1)},
            },
            axes=axes,
            title="Currents and gate (A), positions (rad)",
            aspect=1.3,
        )
        self.pushes = 0
        self._last: tuple | None = None

    def selected(self) -> tuple[str, int]:
        return self.choices[self.joint.value]

    def update(self) -> bool:
        """Push the newest window if anything changed (a new sample or another joint); whether it did."""
        selected = self.selected()
        t, _ = self.telemetry.snapshot(*selected)
        key = (selected, t.size, float(t[-1]) if t.size else None)
        if key == self._last:
            return False
        self._last = key
        self.plot.data = trace_arrays(self.telemetry, *selected)
        self.pushes += 1
        return True
