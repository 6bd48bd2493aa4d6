"""server.ui.traces: the two-chart layout, multi-joint data, Pause, and the CSV/PNG exports.

The layout and the data are pure functions over real :class:`TraceBuffer` objects; the panel runs
on a real viser server and a real :class:`Telemetry` (Zenoh on loopback, no rig), its buffers
filled the way the sampler fills them.
"""

import csv
import io
from pathlib import Path

import numpy as np
import pytest
import viser
from PIL import Image
from rig_runner import free_tcp_port

from agents.config import load_rig
from agents.zenoh_session import ZenohConfig, open_session
from server.ui import traces
from server.ui.telemetry import TRACE_FIELDS, Telemetry, TraceBuffer
from server.ui.traces import (
    MAX_JOINTS,
    NONE,
    Shown,
    TracePanel,
    chart_data,
    current_bands,
    current_series,
    decimate,
    export_csv,
    export_png,
    position_series,
    window_data,
)

ROOT = Path(__file__).resolve().parent.parent
ALOHA = ROOT / "configs" / "aloha.toml"
PAIR = ROOT / "configs" / "xm430_pair.toml"
FIELD = {name: k for k, name in enumerate(TRACE_FIELDS)}


def _fill(buf: TraceBuffer, n: int, t0: float = 0.0, rate_hz: float = 50.0) -> None:
    """Sample k of joint j: leader current k + 100 j, follower 2k, ff 0.5, gate 3, q_l 10 + j, q_f -k."""
    for k in range(n):
        v = np.zeros((len(TRACE_FIELDS), buf.n_joints))
        for j in range(buf.n_joints):
            v[FIELD["leader_current_a"], j] = k + 100 * j
            v[FIELD["follower_current_a"], j] = 2 * k
            v[FIELD["feedforward_a"], j] = 0.5
            v[FIELD["gate_a"], j] = -3.0  # the coordinator's sign: the band is +-|gate|
            v[FIELD["leader_q_rad"], j] = 10 + j
            v[FIELD["follower_q_rad"], j] = -k
        buf.append(t0 + k / rate_hz, v)


def _snap(bufs):
    return lambda pair, joint: bufs[pair].snapshot(joint)


TWO = [Shown("a", "pair", 0), Shown("b", "pair", 2)]


def test_two_charts_one_time_axis_positions_on_their_own_chart():
    cur, pos = current_series(TWO), position_series(TWO)
    assert len(cur) == 1 + 4 * len(TWO) and len(pos) == 1 + 2 * len(TWO)
    assert {s["scale"] for s in cur[1:]} == {"A"} and {s["scale"] for s in pos[1:]} == {"rad"}
    sc_i, sc_q = traces.chart_scales(10.0, "A", 0.1), traces.chart_scales(10.0, "rad", 0.1)
    assert sc_i["x"] == sc_q["x"] and sc_i["x"]["range"] == (-10.0, 0.0)
    assert "rad" not in sc_i and "A" not in sc_q
    cursor = traces.chart_cursor()
    assert cursor["sync"]["key"] == traces.SYNC_KEY and cursor["drag"]["x"] and not cursor["drag"]["y"]
    ax_i, ax_q = traces.chart_axes("A", "A", time_label=False), traces.chart_axes("rad", "rad", time_label=True)
    assert ax_i[1]["size"] == ax_q[1]["size"], "equal y-axis widths keep the two plotting areas aligned in x"
    # each joint's band joins its own gate + and gate - series
    for k, band in enumerate(current_bands(TWO)):
        hi, lo = (cur[int(i)]["label"] for i in band["series"])
        assert hi == f"{TWO[k].label} gate ±" and lo == f"{TWO[k].label} gate -"


def test_line_styles_say_the_role_and_colours_say_the_joint():
    cur = current_series(TWO)
    by_label = {s["label"]: s for s in cur[1:]}
    lead, foll, gate = by_label["a i_l"], by_label["a i_f - i_ff"], by_label["a gate ±"]
    assert "dash" not in lead and foll["dash"] != gate["dash"] and len(foll["dash"]) == 2
    assert {lead["class"], foll["class"], gate["class"]} == {"igbt-solid", "igbt-dashed", "igbt-dotted"}
    assert by_label["a gate -"]["class"] == "igbt-nolegend"  # one token: uPlot's classList.add refuses spaces
    assert all(" " not in s["class"] for s in (*cur, *position_series(TWO)))
    assert by_label["a i_l"]["stroke"] != by_label["b i_l"]["stroke"]
    assert cur[0]["class"] == traces.X_CLASS and traces.X_CLASS in traces.SCRIPT
    pos = position_series(TWO)
    assert [s["class"] for s in pos[1:3]] == ["igbt-solid", "igbt-dashed"]


def test_window_data_cuts_the_window_and_removes_the_feedforward():
    bufs = {"pair": TraceBuffer(3, window_s=30.0, rate_hz=50.0)}
    _fill(bufs["pair"], 1000)  # 20 s
    x, fields = window_data(_snap(bufs), TWO, 5.0)
    assert x[-1] == 0.0 and x[0] >= -5.0 - 1e-9 and x.size == 251
    a, b = fields[TWO[0]], fields[TWO[1]]
    assert a["leader_current_a"][-1] == 999 and b["leader_current_a"][-1] == 999 + 200
    assert a["follower_minus_ff_a"][-1] == pytest.approx(2 * 999 - 0.5)
    cur, pos = chart_data(x, fields, TWO)
    assert len(cur) == len(current_series(TWO)) and len(pos) == len(position_series(TWO))
    assert all(c.size == x.size for c in (*cur, *pos))
    assert cur[1][-1] == 3.0 and cur[2][-1] == -3.0  # the band is +-|gate|
    assert pos[1][-1] == 10.0 and pos[3][-1] == 12.0 and pos[4][-1] == -999.0


def test_an_empty_buffer_gives_one_zero_sample():
    x, fields = window_data(_snap({"pair": TraceBuffer(3)}), TWO, 10.0)
    assert x.tolist() == [0.0] and fields[TWO[0]]["leader_q_rad"].tolist() == [0.0]


def test_long_windows_are_decimated_for_the_page_and_keep_the_newest_sample():
    sl = decimate(1501)
    idx = np.arange(1501)[sl]
    assert idx.size <= traces.MAX_POINTS and idx[-1] == 1500 and np.all(np.diff(idx) == 3)
    assert np.arange(500)[decimate(500)].size == 500


def test_csv_has_every_sample_of_the_window_and_every_field():
    bufs = {"pair": TraceBuffer(3, window_s=30.0, rate_hz=50.0)}
    _fill(bufs["pair"], 1500)
    x, fields = window_data(_snap(bufs), TWO, 30.0)
    rows = list(csv.reader(io.StringIO(export_csv(x, fields, TWO).decode())))
    header, body = rows[0], rows[1:]
    assert header[0] == "t_s" and len(header) == 1 + 7 * len(TWO)
    assert "b/follower_current_minus_ff_a" in header and "a/gate_a" in header
    assert len(body) == 1500, "the CSV is not decimated"
    last = dict(zip(header, body[-1], strict=True))
    assert float(last["t_s"]) == 0.0 and float(body[0][0]) == pytest.approx(-29.98)
    assert float(last["b/leader_current_a"]) == 1699 and float(last["a/follower_current_minus_ff_a"]) == 2997.5
    assert float(last["a/leader_q_rad"]) == 10 and float(last["b/follower_q_rad"]) == -1499


def test_png_is_both_charts_as_an_image():
    bufs = {"pair": TraceBuffer(3)}
    _fill(bufs["pair"], 200)
    x, fields = window_data(_snap(bufs), TWO, 10.0)
    png = export_png(x, fields, TWO, "xm430: the last 10 s")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    img = Image.open(io.BytesIO(png))
    assert img.size == (800, 600)
    px = np.asarray(img.convert("RGB")).reshape(-1, 3)
    blue = np.array([0x3B, 0x78, 0xE6])
    assert np.any(np.all(np.abs(px.astype(int) - blue) < 8, axis=1)), "the first joint's colour is drawn"


@pytest.fixture()
def panel_on(request):
    rig = load_rig(request.param)
    session = open_session(ZenohConfig(mode="peer", listen=(f"tcp/127.0.0.1:{free_tcp_port()}",)))
    server = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    tel = Telemetry(rig, session)  # no rig publishes: only this test appends to its buffers
    panel = TracePanel(server, rig, tel)
    yield rig, tel, panel
    tel.close()
    server.stop()
    session.close()


def _append(tel: Telemetry, pair: str, n: int, t0: float) -> None:
    with tel.lock:
        _fill(tel.traces[pair], n, t0)


@pytest.mark.parametrize("panel_on", [PAIR], indirect=True)
def test_pause_freezes_the_charts_and_the_exports_while_the_buffers_fill(panel_on):
    _rig, tel, panel = panel_on
    _append(tel, "pair", 100, 0.0)
    assert panel.update() and not panel.update(), "nothing new, nothing sent"
    before = panel.currents.data[3].copy()
    panel.toggle_pause()
    assert panel.paused and panel.actions.options == ("Resume", "CSV", "PNG") and "Paused" in panel.note.content
    _append(tel, "pair", 300, 2.0)  # the buffers keep filling: 8 s in all
    assert tel.traces["pair"].appended == 400
    assert not panel.update(), "paused: nothing new is sent"
    np.testing.assert_array_equal(panel.currents.data[3], before)
    _name, frozen_csv = panel.export("csv")
    assert len(frozen_csv.decode().splitlines()) == 1 + 100
    panel.window.value = "5 s"  # changing the window while paused re-cuts the frozen data
    assert panel.positions.data[0][0] >= -5.0 and panel.positions.data[0].size == 100
    panel.toggle_pause()
    assert not panel.paused and panel.actions.options[0] == "Pause"
    assert panel.positions.data[0].size == 5 * 50 + 1, "resumed: the newest 5 s"
    name, live_csv = panel.export("csv")
    assert name.endswith(".csv") and live_csv != frozen_csv


@pytest.mark.parametrize("panel_on", [ALOHA], indirect=True)
def test_several_joints_of_a_14_joint_rig_at_once_capped_at_four(panel_on):
    rig, tel, panel = panel_on
    assert len(panel.choices) == 14 and len(panel.pickers) == MAX_JOINTS
    assert all(NONE in p.options for p in panel.pickers[1:])
    left, right = (p.name for p in rig.pairs)
    _append(tel, left, 50, 0.0)
    _append(tel, right, 50, 0.0)
    labels = list(panel.choices)
    panel.pickers[1].value = labels[8]  # a joint of the other arm
    panel.pickers[2].value = labels[0]  # a repeat of the first is shown once
    panel.pickers[3].value = labels[3]
    shown = panel.shown()
    assert [s.label for s in shown] == [labels[0], labels[8], labels[3]]
    assert len(panel.currents.series) == 1 + 4 * 3 and len(panel.positions.series) == 1 + 2 * 3
    assert len(panel.currents.data) == len(panel.currents.series)
    assert len(panel.currents.bands) == 3
    assert panel.currents.data[3][-1] == 49 + 100 * 0 and panel.currents.data[7][-1] == 49 + 100 * 1
    assert panel.positions.series[3]["label"] == f"{labels[8]} q_l"
    header = panel.export("csv")[1].decode().splitlines()[0].split(",")
    assert len(header) == 1 + 7 * 3 and header[1].startswith(labels[0] + "/")
