"""The "rig is slowed" banner (server/ui/health.py) and the page's light updates (issue 18 part 1).

Unit tests of the sag rule, the banner's text and its hysteresis, the pose threshold and the
change-only traces; and the banner in a real headless chromium (Playwright, as
tests/test_ui_browser.py): the UI runs in this process on a real viser server against ArmStates
published here with a chosen ``tick_rate_hz`` (the xm430_pair's agents target 250 Hz), so the
test needs no rig that the machine cannot keep up.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest
from rig_runner import free_tcp_port

from agents import messages as wire
from agents.config import load_rig
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import wait_for
from server.ui import health
from server.ui.scene import _moved

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "xm430_pair.toml"


def _state(arm: str, seq: int, rate_hz: float) -> wire.ArmState:
    return wire.ArmState(
        seq=seq,
        stamp_ns=time.time_ns(),
        arm=arm,
        q_rad=[0.2],
        dq_rad_s=[0.0],
        current_a=[0.01],
        hardware_error=[0],
        servo=["position"],
        torque_on=[True],
        goal_position_rad=[0.2],
        goal_current_a=[0.5],
        tick_rate_hz=rate_hz,
    )


class FakeTelemetry:
    def __init__(self, states: dict[str, wire.ArmState], age_s: float = 0.05) -> None:
        self.states, self.age_s = states, age_s

    def state(self, arm):
        return self.states.get(arm)

    def state_age_s(self, arm):
        return self.age_s if arm in self.states else None


def test_an_arm_below_90_percent_of_its_target_is_slow_and_stale_or_missing_states_say_nothing():
    rig = load_rig(CONFIG)
    assert rig.arm("leader").rate_hz == 250.0
    tel = FakeTelemetry({"leader": _state("leader", 1, 226.0), "follower": _state("follower", 1, 224.0)})
    assert health.slow_arms(rig, tel) == [("follower", 224.0, 250.0)]  # 226 >= 225 = 90 % of 250
    assert health.slow_arms(rig, FakeTelemetry({"leader": _state("leader", 1, 10.0)}, age_s=5.0)) == []
    assert health.slow_arms(rig, FakeTelemetry({"leader": _state("leader", 1, 0.0)})) == []  # not measured yet
    assert health.slow_arms(rig, FakeTelemetry({})) == []


def test_the_banner_names_the_slow_arms_the_load_and_the_open_pages():
    text = health.banner_text([("leader", 120.0, 250.0)], "CPU load 3.2 on 2 cores (the CPU is saturated)", 1)
    assert text.startswith("the rig is slowed: leader 120 Hz of 250 Hz (48 %)")
    assert "CPU load 3.2 on 2 cores" in text and "1 page open" in text and "software WebGL" in text
    assert "2 pages open" in health.banner_text([("f", 1.0, 2.0)], "", 2)
    assert health.load_text().startswith("CPU load ") and f"on {os.cpu_count()} core" in health.load_text()
    assert "&lt;b&gt;" in health.banner_html("<b>")  # escaped


class _Html:
    def __init__(self) -> None:
        self.content, self.visible, self.sends = "", False, 0

    def __setattr__(self, name, value):
        if name in ("content", "visible") and getattr(self, name, None) != value:
            object.__setattr__(self, "sends", getattr(self, "sends", 0) + 1)
        object.__setattr__(self, name, value)


class _Server:
    def __init__(self) -> None:
        self.element = _Html()
        self.gui = self

    def add_html(self, content, visible=True):
        self.element.content, self.element.visible = content, visible
        return self.element

    def get_clients(self):
        return {1: object()}


def test_the_banner_shows_on_a_sag_and_clears_one_second_after_the_rates_recover():
    rig = load_rig(CONFIG)
    now = [100.0]
    states = {"leader": _state("leader", 1, 249.0), "follower": _state("follower", 1, 248.0)}
    server = _Server()
    h = health.RigHealth(server, rig, FakeTelemetry(states), clock=lambda: now[0])
    assert not h.update() and not server.element.visible
    states["follower"] = _state("follower", 2, 150.0)
    assert h.update() and server.element.visible
    assert "follower 150 Hz of 250 Hz (60 %)" in server.element.content and "1 page open" in server.element.content
    sends = server.element.sends
    assert h.update() and server.element.sends == sends  # the same text is not sent again
    states["follower"] = _state("follower", 3, 249.0)
    now[0] += 0.5
    assert h.update() and server.element.visible  # not yet: no flicker at the threshold
    now[0] += 0.6
    assert not h.update() and not server.element.visible


def test_a_pose_is_sent_again_only_past_the_threshold():
    assert _moved((0.1, 0.2), None, 0.003)
    assert not _moved((0.1, 0.2), (0.1, 0.2), 0.0)
    assert _moved((0.1001, 0.2), (0.1, 0.2), 0.0)  # threshold 0: any change (as before)
    assert not _moved((0.102, 0.2), (0.1, 0.2), 0.003)
    assert _moved((0.1, 0.2035), (0.1, 0.2), 0.003)
    assert _moved((0.1,), (0.1, 0.2), 0.003)  # another joint count: sent


@pytest.mark.slow
@pytest.mark.system
def test_the_page_shows_the_banner_while_the_rates_sag_and_not_otherwise():
    from chromium import CHROMIUM, launch

    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is absent: install it with `sudo scripts/install_test_deps.sh`")
    sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright (the test extra)")
    from server.ui.app import UiApp, UiOptions

    rig = load_rig(CONFIG)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    agents = open_session(ZenohConfig(mode="peer", listen=(endpoint,)))
    ui_session = open_session(ZenohConfig(mode="peer", connect=(endpoint,)))
    rate = {"hz": 249.0}
    stop = threading.Event()

    def publish() -> None:
        seq = 0
        while not stop.is_set():
            seq += 1
            for arm in rig.arms:
                agents.put(wire.key(rig.name, arm, "state"), wire.encode(_state(arm, seq, rate["hz"])))
            stop.wait(0.02)

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    app = None
    try:
        app = UiApp(rig, ui_session, UiOptions(port=free_tcp_port()))
        assert wait_for(lambda: app.telemetry.state("follower") is not None, 10)
        with sync_api.sync_playwright() as p:
            browser = launch(p)
            try:
                page = browser.new_page(viewport={"width": 1280, "height": 760})
                page.set_default_timeout(30_000)
                page.goto(app.url)
                page.get_by_role("button", name="STOP", exact=True).wait_for()
                banner = page.get_by_text("the rig is slowed")
                time.sleep(2.0)  # a few panel ticks at full rate
                assert banner.count() == 0 or not banner.first.is_visible(), "banner while the rates are fine"
                assert not app.health.slowed
                rate["hz"] = 150.0
                banner.first.wait_for(state="visible", timeout=15_000)
                text = banner.first.inner_text()
                assert "leader 150 Hz of 250 Hz (60 %)" in text and "follower 150 Hz" in text, text
                assert "CPU load" in text and "1 page open" in text, text
                assert app.health.slowed
                rate["hz"] = 249.0
                assert wait_for(lambda: banner.count() == 0 or not banner.first.is_visible(), 15), (
                    "the banner stayed after the rates recovered"
                )
                assert not app.health.slowed
            finally:
                browser.close()
    finally:
        stop.set()
        publisher.join(2)
        if app is not None:
            app.close()
        ui_session.close()
        agents.close()
