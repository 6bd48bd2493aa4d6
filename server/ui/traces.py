"""Live traces (uPlot): two stacked charts on one time axis, up to four joints at once.

- **Currents** (A): per shown joint, the IGBT gate ``+-|alpha (i_f - i_ff)|`` as a band
  (dotted edges, translucent fill; in IGBT the leader's current cannot leave it), the
  leader's current ``i_l`` (solid) and the follower's current minus the gravity feedforward
  ``i_f - i_ff`` (dashed).
- **Positions** (rad): per shown joint, the leader's ``q_l`` (solid) and the follower's
  ``q_f`` (dashed), on their own chart and scale, so a wound-up leader no longer flattens
  the currents.

Each joint has one colour; the line style says leader (solid), follower (dashed) or gate
(dotted), and the legend's markers are drawn as those lines (:data:`SCRIPT`). Both charts
share the x range (the last ``window`` seconds, 0 = now), a synchronised cursor and
drag-to-zoom on x; a double click on either resets both. The legend shows the values under
the cursor, and the newest values when the pointer is elsewhere.

Controls: the joints (``Joint`` and, folded, up to :data:`MAX_JOINTS` - 1 more), the window
(2, 5, 10 or 30 s), Pause (freezes the charts and the exports; the buffers keep filling),
and Export CSV / Export PNG of what is shown, at the full sampling rate.

:func:`data_series`, :data:`SERIES_LABELS` and :func:`trace_arrays` are the older single-chart
layout of one joint, which the replay (``server/recording/replay_ui.py``) still uses.
"""

from __future__ import annotations

import copy
import csv
import io
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import viser
import viser.uplot as vu
from viser import _messages

from agents.config import RigConfig
from server.ui.telemetry import TRACE_FIELDS, Telemetry

BLUE, ORANGE, GREEN = "#3b78e6", "#f58c28", "#2e9e5b"

JOINT_COLOURS = ("#3b78e6", "#f58c28", "#2e9e5b", "#c2379a")
"""One colour per shown joint, in the order the joints are picked."""
MAX_JOINTS = len(JOINT_COLOURS)
"""At most this many joints are shown at once (16 current lines and 8 position lines)."""
WINDOWS_S = {"2 s": 2.0, "5 s": 5.0, "10 s": 10.0, "30 s": 30.0}
"""The window choices (the telemetry keeps 30 s)."""
MAX_POINTS = 600
"""Points per series sent to the page; a longer window is decimated (the exports are not)."""
NONE = "(none)"
ACTIONS = ("Pause", "CSV", "PNG")
RESUME = "Resume"
SYNC_KEY = "igbt-live-traces"
X_CLASS = "igbt-trace-x"
"""The x series' class: how :data:`SCRIPT` finds the two live charts."""
Y_AXIS_PX = 56
"""Both charts' y axes have this fixed width, so their plotting areas line up in x."""

DASH = {"solid": (), "dashed": (7.0, 4.0), "dotted": (1.5, 3.0)}


def data_series() -> tuple[vu.Series, ...]:
    """The replay's single chart: gate band, both currents and both positions (after the x series)."""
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
    """The single-chart data tuple (x first) for one joint: see :data:`SERIES_LABELS`."""
    t, v = telemetry.snapshot(pair, joint)
    if t.size == 0:
        t = np.zeros(1)
        v = {k: np.zeros(1) for k in TRACE_FIELDS}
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


# -- the two-chart layout ----------------------------------------------------------------------
@dataclass(frozen=True)
class Shown:
    """One shown joint: its dropdown label, pair and index."""

    label: str
    pair: str
    joint: int


def _rgba(hex_colour: str, alpha: float) -> str:
    r, g, b = (int(hex_colour[i : i + 2], 16) for i in (1, 3, 5))
    return f"rgba({r}, {g}, {b}, {alpha})"


def _line(label: str, colour: str, style: str, scale: str, width: float) -> vu.Series:
    s = vu.Series(label=label, stroke=colour, width=width, scale=scale, points={"show": False})
    s["class"] = f"igbt-{style}"
    if DASH[style]:
        s["dash"] = DASH[style]
    return s


CURRENT_ROLES = ("gate +", "gate -", "i_l", "i_f - i_ff")
POSITION_ROLES = ("q_l", "q_f")


def current_series(shown: Sequence[Shown]) -> tuple[vu.Series, ...]:
    """The current chart's series: x, then per joint gate +, gate -, i_l, i_f - i_ff."""
    out: list[vu.Series] = [_x_series()]
    for k, s in enumerate(shown):
        c = JOINT_COLOURS[k]
        gate_minus = _line(f"{s.label} gate -", c, "dotted", "A", 1.0)
        gate_minus["class"] = (
            "igbt-nolegend"  # the band has one legend entry, gate + (one class: uPlot adds it as a token)
        )
        out += [
            _line(f"{s.label} gate ±", c, "dotted", "A", 1.0),
            gate_minus,
            _line(f"{s.label} i_l", c, "solid", "A", 2.0),
            _line(f"{s.label} i_f - i_ff", c, "dashed", "A", 2.0),
        ]
    return tuple(out)


def position_series(shown: Sequence[Shown]) -> tuple[vu.Series, ...]:
    """The position chart's series: x, then per joint q_l, q_f."""
    out: list[vu.Series] = [_x_series()]
    for k, s in enumerate(shown):
        c = JOINT_COLOURS[k]
        out += [_line(f"{s.label} q_l", c, "solid", "rad", 2.0), _line(f"{s.label} q_f", c, "dashed", "rad", 2.0)]
    return tuple(out)


def _x_series() -> vu.Series:
    s = vu.Series(label="t (s)")
    s["class"] = X_CLASS
    return s


def current_bands(shown: Sequence[Shown]) -> tuple[vu.Band, ...]:
    """Each joint's gate band, between its gate + and gate - series."""
    return tuple(vu.Band(series=(1 + 4 * k, 2 + 4 * k), fill=_rgba(JOINT_COLOURS[k], 0.12)) for k in range(len(shown)))


def chart_scales(window_s: float, unit: str, soft_half: float) -> dict[str, vu.Scale]:
    """x fixed to the window (drag-to-zoom within it), y auto-ranged but never narrower than +-``soft_half``."""
    return {
        "x": vu.Scale(time=False, auto=False, range=(-window_s, 0.0)),
        unit: {"auto": True, "range": _soft_range(soft_half)},
    }


def chart_axes(unit_label: str, unit: str, *, time_label: bool) -> tuple[vu.Axis, ...]:
    """The time axis (labelled on the lower chart only) and the y axis, of fixed width."""
    x = vu.Axis(side=2, label="time (s, 0 = now)") if time_label else vu.Axis(side=2, size=28)
    return (x, vu.Axis(label=unit_label, scale=unit, side=3, size=Y_AXIS_PX))


def chart_cursor() -> vu.Cursor:
    """Shared between both charts: the cursor moves on both, a drag on x zooms both."""
    return vu.Cursor(
        sync={"key": SYNC_KEY, "scales": ("x", None), "setSeries": False},
        drag={"x": True, "y": False, "setScale": True},
    )


Snapshot = Callable[[str, int], tuple[np.ndarray, dict[str, np.ndarray]]]
"""``(pair, joint) -> (times, fields)``, like :meth:`Telemetry.snapshot`."""


def window_data(
    snapshot: Snapshot, shown: Sequence[Shown], window_s: float
) -> tuple[np.ndarray, dict[Shown, dict[str, np.ndarray]]]:
    """Times (s, 0 = the newest sample) and, per shown joint, each field plus ``follower_minus_ff_a``, at full rate.

    All shown joints are put on the times of the first one with samples (the sampler appends to
    every pair at the same instants; a pair that has no samples yet reads zeros).
    """
    per = {s: snapshot(s.pair, s.joint) for s in shown}
    ref = next((t for t, _ in per.values() if t.size), np.zeros(0))
    names = (*TRACE_FIELDS, "follower_minus_ff_a")
    if ref.size == 0:
        return np.zeros(1), {s: {k: np.zeros(1) for k in names} for s in shown}
    keep = ref >= ref[-1] - window_s - 1e-9
    tk = ref[keep]
    out = {}
    for s, (t, v) in per.items():
        if t.size == 0:
            fields = {k: np.zeros(tk.size) for k in TRACE_FIELDS}
        elif t.size == ref.size and np.array_equal(t, ref):
            fields = {k: v[k][keep] for k in TRACE_FIELDS}
        else:
            fields = {k: np.interp(tk, t, v[k]) for k in TRACE_FIELDS}
        fields["follower_minus_ff_a"] = fields["follower_current_a"] - fields["feedforward_a"]
        out[s] = fields
    return tk - ref[-1], out


def decimate(n: int, max_points: int = MAX_POINTS) -> slice:
    """Every k-th sample, the newest kept, so at most ``max_points`` remain."""
    step = max(1, math.ceil(n / max_points))
    return slice((n - 1) % step, None, step)


def chart_data(
    x: np.ndarray,
    fields: Mapping[Shown, Mapping[str, np.ndarray]],
    shown: Sequence[Shown],
    max_points: int = MAX_POINTS,
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """The two charts' data tuples, in the order of :func:`current_series` and :func:`position_series`."""
    sl = decimate(x.size, max_points)
    cur: list[np.ndarray] = [x[sl]]
    pos: list[np.ndarray] = [x[sl]]
    for s in shown:
        f = fields[s]
        gate = np.abs(f["gate_a"])[sl]
        cur += [gate, -gate, f["leader_current_a"][sl], f["follower_minus_ff_a"][sl]]
        pos += [f["leader_q_rad"][sl], f["follower_q_rad"][sl]]
    return tuple(cur), tuple(pos)


CSV_FIELDS = (
    ("leader_current_a", "leader_current_a"),
    ("follower_current_a", "follower_current_a"),
    ("feedforward_a", "feedforward_a"),
    ("follower_minus_ff_a", "follower_current_minus_ff_a"),
    ("gate_a", "gate_a"),
    ("leader_q_rad", "leader_q_rad"),
    ("follower_q_rad", "follower_q_rad"),
)


def export_csv(x: np.ndarray, fields: Mapping[Shown, Mapping[str, np.ndarray]], shown: Sequence[Shown]) -> bytes:
    """One row per sample (oldest first): ``t_s`` (0 = the newest) and every field of every shown joint."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["t_s", *(f"{s.label}/{col}" for s in shown for _, col in CSV_FIELDS)])
    cols = [fields[s][key] for s in shown for key, _ in CSV_FIELDS]
    for i in range(x.size):
        w.writerow([f"{x[i]:.4f}", *(f"{c[i]:.6g}" for c in cols)])
    return buf.getvalue().encode()


def export_png(
    x: np.ndarray, fields: Mapping[Shown, Mapping[str, np.ndarray]], shown: Sequence[Shown], title: str
) -> bytes:
    """The two charts as one PNG (matplotlib, Agg), in the page's colours and line styles."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8.0, 6.0), dpi=100, layout="constrained")
    ax_i, ax_q = fig.subplots(2, 1, sharex=True)
    styles = {"solid": "-", "dashed": "--", "dotted": ":"}
    for k, s in enumerate(shown):
        c, f = JOINT_COLOURS[k], fields[s]
        gate = np.abs(f["gate_a"])
        ax_i.fill_between(x, -gate, gate, color=c, alpha=0.12, linewidth=0)
        ax_i.plot(x, gate, styles["dotted"], color=c, linewidth=1, label=f"{s.label} gate ±")
        ax_i.plot(x, -gate, styles["dotted"], color=c, linewidth=1)
        ax_i.plot(x, f["leader_current_a"], styles["solid"], color=c, linewidth=1.5, label=f"{s.label} i_l")
        ax_i.plot(x, f["follower_minus_ff_a"], styles["dashed"], color=c, linewidth=1.5, label=f"{s.label} i_f - i_ff")
        ax_q.plot(x, f["leader_q_rad"], styles["solid"], color=c, linewidth=1.5, label=f"{s.label} q_l")
        ax_q.plot(x, f["follower_q_rad"], styles["dashed"], color=c, linewidth=1.5, label=f"{s.label} q_f")
    ax_i.set_title(title, fontsize=10)
    ax_i.set_ylabel("current (A)")
    ax_q.set_ylabel("position (rad)")
    ax_q.set_xlabel("time (s, 0 = newest sample)")
    for ax in (ax_i, ax_q):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=min(4, max(1, len(shown))), loc="upper left")
    out = io.BytesIO()
    fig.savefig(out, format="png")
    return out.getvalue()


class Frozen:
    """A copy of every pair's trace buffer as it was at one moment (what Pause shows)."""

    def __init__(self, telemetry: Telemetry) -> None:
        with telemetry.lock:
            self.traces = copy.deepcopy(telemetry.traces)

    def snapshot(self, pair: str, joint: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        return self.traces[pair].snapshot(joint)


SCRIPT = f"""
if (!window.__igbtTraces) {{
  window.__igbtTraces = true;
  const style = document.createElement("style");
  style.textContent = `
    .uplot .u-legend .u-series.igbt-solid .u-marker,
    .uplot .u-legend .u-series.igbt-dashed .u-marker,
    .uplot .u-legend .u-series.igbt-dotted .u-marker {{
      width: 1.8em !important; height: 0 !important; background: none !important;
      border-width: 0 0 2px 0 !important; vertical-align: middle;
    }}
    .uplot .u-legend .u-series.igbt-solid .u-marker {{ border-style: solid !important; }}
    .uplot .u-legend .u-series.igbt-dashed .u-marker {{ border-style: dashed !important; }}
    .uplot .u-legend .u-series.igbt-dotted .u-marker {{ border-style: dotted !important; }}
    .uplot .u-legend .u-series.igbt-nolegend {{ display: none !important; }}
  `;
  document.head.appendChild(style);
  const ours = () => {{
    const reg = (window.__viserTestpoints || {{}}).uplots || {{}};
    return Object.values(reg).map((r) => r.chart).filter(
      (u) => u && u.series && u.series[0] && u.series[0].class === "{X_CLASS}" && u.root && u.root.isConnected);
  }};
  const latest = (u) => {{
    const n = u.data && u.data[0] ? u.data[0].length : 0;
    if (n > 0 && !(u.cursor.left >= 0) && u.legend.idx !== n - 1) u.setLegend({{idx: n - 1}}, false);
  }};
  window.__igbtTracesLatest = latest;
  setInterval(() => {{
    for (const u of ours()) {{
      if (!u.__igbt) {{
        u.__igbt = true;
        const draw = u.hooks.draw || (u.hooks.draw = []);
        if (!draw.includes(latest)) draw.push(latest);
        u.over.addEventListener("dblclick", () => setTimeout(() => {{
          for (const v of ours()) if (v !== u) v.setScale("x", {{min: u.scales.x.min, max: u.scales.x.max}});
        }}, 0));
        u.over.addEventListener("mouseleave", () => setTimeout(() => latest(u), 0));
      }}
      latest(u);
    }}
  }}, 200);
}}
"""
"""Sent once: legend markers drawn as their lines, the newest values in the legend when the
pointer is off the charts, and a double click's zoom reset applied to both charts. It finds the
charts through viser 1.1.1's ``window.__viserTestpoints.uplots`` registry (UplotComponent.tsx)."""


class TracePanel:
    """The joint pickers, window, Pause, exports and the two charts; :meth:`update` pushes the newest window."""

    def __init__(self, server: viser.ViserServer, rig: RigConfig, telemetry: Telemetry) -> None:
        self.server = server
        self.rig = rig
        self.telemetry = telemetry
        self.choices = joint_choices(rig)
        labels = tuple(self.choices)
        gui = server.gui
        self.pickers = [
            gui.add_dropdown("Joint", labels, initial_value=labels[0], hint="the first joint the traces show")
        ]
        if len(labels) > 1:
            with gui.add_folder(f"More joints (up to {MAX_JOINTS})", expand_by_default=False):
                for k in range(2, MAX_JOINTS + 1):
                    self.pickers.append(
                        gui.add_dropdown(
                            f"Joint {k}", (NONE, *labels), initial_value=NONE, hint=f"a {k}th joint on the same charts"
                        )
                    )
        longest = max(buf.window_s for buf in telemetry.traces.values())
        windows = tuple(k for k, v in WINDOWS_S.items() if v <= longest + 1e-9) or ("10 s",)
        self.window = gui.add_dropdown(
            "Window",
            windows,
            initial_value="10 s" if "10 s" in windows else windows[-1],
            hint="how many seconds the charts and the exports cover",
        )
        self.actions = gui.add_button_group(
            "Traces",
            ACTIONS,
            hint="Pause freezes the charts and the exports (the traces keep recording); CSV and PNG "
            "download what the charts show (the CSV at the full 50 Hz)",
        )
        self.frozen: Frozen | None = None
        self.paused_at: float | None = None
        self._lock = threading.Lock()
        shown = self.shown()
        window_s = self.window_s()
        x, fields = window_data(self._source(), shown, window_s)
        cur, pos = chart_data(x, fields, shown)
        self.currents = gui.add_uplot(
            data=cur,
            series=current_series(shown),
            bands=current_bands(shown),
            scales=chart_scales(window_s, "A", 0.1),
            axes=chart_axes("A", "A", time_label=False),
            cursor=chart_cursor(),
            legend=vu.Legend(live=True),
            title="Currents (A) and the IGBT gate",
            aspect=1.5,
        )
        self.positions = gui.add_uplot(
            data=pos,
            series=position_series(shown),
            scales=chart_scales(window_s, "rad", 0.1),
            axes=chart_axes("rad", "rad", time_label=True),
            cursor=chart_cursor(),
            legend=vu.Legend(live=True),
            title="Positions (rad)",
            aspect=1.8,
        )
        self.note = gui.add_markdown(self._note())
        gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=SCRIPT))
        self.pushes = 0
        self._layout: tuple = (tuple(shown), window_s)
        self._last: tuple | None = None
        self.actions.on_click(lambda e: self._on_action(e.client, e.target.value))
        for p in (*self.pickers, self.window):
            p.on_update(lambda _: self._refresh())

    # -- what is shown -----------------------------------------------------------------------
    def shown(self) -> list[Shown]:
        """The picked joints, first pick first, without repeats, at most :data:`MAX_JOINTS`."""
        out: list[Shown] = []
        for p in self.pickers:
            label = p.value
            if label in self.choices and all(s.label != label for s in out):
                out.append(Shown(label, *self.choices[label]))
        return out[:MAX_JOINTS]

    def selected(self) -> tuple[str, int]:
        """The first shown joint (pair, index)."""
        first = self.shown()[0]
        return first.pair, first.joint

    def window_s(self) -> float:
        return WINDOWS_S.get(self.window.value, 10.0)

    def _source(self) -> Snapshot:
        return self.frozen.snapshot if self.frozen is not None else self.telemetry.snapshot

    def _appended(self, pair: str) -> int:
        return (self.frozen.traces if self.frozen is not None else self.telemetry.traces)[pair].appended

    def data(self) -> tuple[np.ndarray, dict[Shown, dict[str, np.ndarray]], list[Shown]]:
        """What the charts show now (full rate): times, per-joint fields, and the joints."""
        shown = self.shown()
        x, fields = window_data(self._source(), shown, self.window_s())
        return x, fields, shown

    # -- pause and exports ------------------------------------------------------------------
    @property
    def paused(self) -> bool:
        return self.frozen is not None

    def toggle_pause(self) -> None:
        """Freeze (or follow again); the charts get the frozen data before the button says Resume."""
        with self._lock:
            if self.frozen is None:
                self.frozen = Frozen(self.telemetry)
                self.paused_at = time.time()
            else:
                self.frozen = None
                self.paused_at = None
            self._last = None
        self.update()
        self.actions.options = (RESUME, *ACTIONS[1:]) if self.paused else ACTIONS
        self.note.content = self._note()

    def _note(self) -> str:
        if self.paused_at is not None:
            at = time.strftime("%H:%M:%S", time.localtime(self.paused_at))
            return f"**Paused** at {at}: the charts and the exports hold that moment (the traces keep recording)."
        return "Live: drag across a chart to zoom in time, double-click to zoom out."

    def export(self, kind: str) -> tuple[str, bytes]:
        """The file name and the bytes of a CSV or PNG of what is shown."""
        x, fields, shown = self.data()
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(self.paused_at or time.time()))
        name = f"{self.rig.name}-traces-{stamp}.{kind}"
        if kind == "csv":
            return name, export_csv(x, fields, shown)
        title = f"{self.rig.name}: the last {self.window_s():g} s" + (" (paused)" if self.paused else "")
        return name, export_png(x, fields, shown, title)

    def _on_action(self, client: viser.ClientHandle | None, action: str) -> None:
        if action in (ACTIONS[0], RESUME):
            self.toggle_pause()
        elif action in ACTIONS[1:] and client is not None:
            name, content = self.export(action.lower())
            client.send_file_download(name, content, save_immediately=True)

    def _refresh(self) -> None:
        self.update()

    # -- pushing --------------------------------------------------------------------------------
    def update(self) -> bool:
        """Push the newest window if anything changed (new sample, joints, window, pause); whether it did."""
        with self._lock:
            shown = self.shown()
            window_s = self.window_s()
            marks = tuple((p, self._appended(p)) for p in sorted({s.pair for s in shown}))
            key = (tuple(shown), window_s, marks, self.paused)
            if key == self._last:
                return False
            self._last = key
            x, fields = window_data(self._source(), shown, window_s)
            cur, pos = chart_data(x, fields, shown)
            layout = (tuple(shown), window_s)
            with self.server.atomic():
                if layout != self._layout:  # new series or x range: the charts are rebuilt once
                    self._layout = layout
                    for plot, series, unit in (
                        (self.currents, current_series(shown), "A"),
                        (self.positions, position_series(shown), "rad"),
                    ):
                        plot.series = series
                        plot.scales = chart_scales(window_s, unit, 0.1)
                    self.currents.bands = current_bands(shown)
                self.currents.data = cur
                self.positions.data = pos
            self.pushes += 1
            return True
