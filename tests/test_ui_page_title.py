"""The browser tab's title (issue 18 part 5): the rig, the mode and ``● REC`` while recording.

viser 1.1.1 only names the control panel; the page carries the title in a hidden element that one
script, sent once, copies into ``document.title`` (server/ui/page_title.py). Checked in-process on
the server side: the element's content follows the mode and the recorder, the script is queued
once and reads that element. (The headless-chromium check of ``document.title`` belongs with the
browser tests.)"""

from __future__ import annotations

import time

import pytest
from rig_runner import free_tcp_port

from agents import messages as wire
from agents.config import load_rig, shipped_config
from agents.zenoh_session import ZenohConfig, open_session
from server.ui import page_title as pt


def test_the_markup_carries_the_title_escaped_and_the_script_reads_it():
    text = 'igbt · a<b> & "c"'
    out = pt.markup(text)
    assert out.startswith(f"<span {pt.ATTRIBUTE}=") and out.endswith(" hidden></span>")
    assert "&lt;b&gt; &amp; &quot;c&quot;" in out and "<b>" not in out
    assert f'querySelector("[{pt.ATTRIBUTE}]")' in pt.SCRIPT and "document.title = text" in pt.SCRIPT


def test_a_themed_server_s_tab_title_starts_as_its_label_and_follows_assignments():
    from server.ui.app import page_title, themed_server

    server = themed_server("127.0.0.1", free_tcp_port(), "igbt replay · koch · episode 2")
    try:
        title = page_title(server)
        assert title.text == "igbt replay · koch · episode 2"
        assert pt.markup("igbt replay · koch · episode 2") == title._html.content
        title.text = "other"
        assert title._html.content == pt.markup("other")
    finally:
        server.stop()


@pytest.fixture
def ui():
    from server.ui.app import UiApp, UiOptions

    rig = load_rig(shipped_config("xm430_pair"))
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    app = UiApp(rig, session, UiOptions(port=free_tcp_port()))
    yield app
    app.close()
    session.close()


def test_the_live_ui_s_tab_title_shows_the_rig_the_mode_and_rec_while_recording(ui):
    from server.ui.app import page_title

    ui._show_mode("frbt", False)
    assert page_title(ui.server).text == "igbt · xm430_pair · FRBT"
    st = wire.RecorderStatus(
        seq=1,
        stamp_ns=time.time_ns(),
        rig="xm430_pair",
        dataset="/d",
        task="t",
        phase="recording",
        episode_index=3,
        episodes_saved=3,
        episodes_total=3,
        episodes_target=0,
        elapsed_s=12.2,
        phase_time_s=30.0,
        frames=610,
        fps=50.0,
    )
    with ui.recording._lock:
        ui.recording.latest, ui.recording._rx_s = st, time.monotonic() + 3600.0  # heard "now" for the test
    ui._show_mode("frbt", False)
    title = page_title(ui.server)
    assert title.text == "igbt · xm430_pair · FRBT · ● REC 3 12s"
    assert title._html.content == pt.markup("igbt · xm430_pair · FRBT · ● REC 3 12s")
    with ui.recording._lock:
        ui.recording.latest = wire.RecorderStatus(
            **{**{f: getattr(st, f) for f in st.__struct_fields__}, "phase": "resetting"}
        )
    ui._show_mode("igbt", False)
    assert page_title(ui.server).text == "igbt · xm430_pair · IGBT", "no ● REC between episodes"
