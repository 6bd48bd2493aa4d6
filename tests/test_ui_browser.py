"""The UI in a real browser: Playwright driving Debian's headless chromium against `igbt demo`.

The demo (router, coordinator, emulated buses, agents, and `igbt ui`) runs as a
subprocess on the emulated xm430_pair; an observer session reads back over Zenoh
what the clicks did. Screenshots go to test-artifacts/. Needs /usr/bin/chromium
(`scripts/install_test_deps.sh` installs it) and the `playwright` package; never
run `playwright install` (it downloads another browser).
"""

from __future__ import annotations

import io
import os
import time
from pathlib import Path

import numpy as np
import pytest
from chromium import CHROMIUM, launch
from rig_runner import Observer, free_tcp_port
from ui_rig import lenient_config, start_demo

from agents.config import load_rig
from server.launcher import wait_for

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "xm430_pair.toml"
ARTIFACTS = ROOT / "test-artifacts"

pytestmark = [pytest.mark.slow, pytest.mark.system]

if not os.path.exists(CHROMIUM):
    pytest.skip(
        f"{CHROMIUM} is absent: install it with `sudo scripts/install_test_deps.sh` (apt-get install chromium)",
        allow_module_level=True,
    )
sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright (the test extra)")


def alive(demo) -> None:
    child = demo["child"]
    assert child.proc.poll() is None, "igbt demo exited:\n" + "\n".join(child.lines[-20:])


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    zenoh_port, ui_port = free_tcp_port(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zenoh_port}"
    config = lenient_config(CONFIG, tmp_path_factory.mktemp("rig"), rate_hz=250.0)
    dataset = tmp_path_factory.mktemp("rec") / "ds"
    observer = child = None
    for attempt in (1, 2, 3):  # a loaded shared machine can fault an emulated bus at start-up
        child = start_demo(
            config, endpoint, "--ui-port", str(ui_port), "--record", str(dataset), "--task", "browser test"
        )
        try:
            observer = Observer(load_rig(config), endpoint)
        except Exception as e:  # noqa: BLE001 - whatever stops the observer joining, retry with a fresh demo
            print(f"igbt demo attempt {attempt}: the observer could not join: {e!r}")
            observer = None
        if (
            observer is not None
            and wait_for(
                lambda child=child, observer=observer: (
                    child.proc.poll() is not None or (observer.status is not None and len(observer.states) == 2)
                ),
                20,
            )
            and child.proc.poll() is None
        ):
            break
        if observer is not None:
            observer.close()
            observer = None
        child.stop(timeout_s=20)
        print(f"igbt demo attempt {attempt} failed:\n" + "\n".join(child.lines[-10:]))
    else:
        raise AssertionError("igbt demo never came up with states and a status")
    try:
        yield {"url": f"http://127.0.0.1:{ui_port}", "observer": observer, "child": child, "dataset": dataset}
    finally:
        if observer is not None:
            observer.close()
        code = child.stop(timeout_s=20)
        if code not in (0, None, -2, 130):
            print("\n".join(child.lines[-30:]))


@pytest.fixture(scope="module")
def page(demo):
    with sync_api.sync_playwright() as p:
        browser = launch(p)
        page = browser.new_page(viewport={"width": 1280, "height": 760})
        page.set_default_timeout(60_000)  # software rendering on a busy 2-core machine
        page.goto(demo["url"])
        # A readiness wait, not a timing goal: on this 2-core machine under the suite's own load the
        # first page load (viser's bundle, SwiftShader start-up) took 15-30 s and more.
        page.get_by_role("button", name="STOP", exact=True).wait_for(timeout=90_000)
        yield page
        browser.close()


def _png(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(int)


NO_3D = "canvas:not(.uplot canvas) { display: none !important; }"


def without_3d(page) -> None:
    """Stop painting the 3D view (software WebGL costs the core that the rig and the clicks need).

    Every test but the first needs no 3D. Each test calls this, so that it also holds when the test
    runs alone (``-k``): a page still drawing its 3D view in software on a loaded machine is what
    left Playwright's clicks waiting 60 s for the page's main thread (issue 18 part 1).
    """
    if not page.evaluate("() => !!document.getElementById('igbt-no-3d')"):
        page.add_style_tag(content=NO_3D)
        page.evaluate("() => { const s = document.querySelectorAll('style'); s[s.length - 1].id = 'igbt-no-3d'; }")


def _select(page, label: str, option: str) -> None:
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option).click()


def test_page_loads_and_the_3d_canvas_renders_both_arms(page):
    ARTIFACTS.mkdir(exist_ok=True)
    canvas = page.locator("canvas").first
    canvas.wait_for(timeout=90_000)
    time.sleep(3.0)  # a few frames of software rendering
    page.screenshot(path=str(ARTIFACTS / "ui_page.png"))
    img = _png(canvas.screenshot(path=str(ARTIFACTS / "ui_canvas.png")))
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    blue = int(((b > r + 60) & (b > g + 20)).sum())  # the leader (blue)
    orange = int(((r > b + 80) & (g > b + 20) & (r > g)).sum())  # the follower (orange)
    assert blue > 50 and orange > 50, f"arms not rendered: {blue} blue, {orange} orange pixels"
    assert "xm430_pair" in page.content()
    without_3d(page)  # the rest needs no 3D


def test_choosing_frbt_in_the_dropdown_switches_the_coordinator(page, demo):
    without_3d(page)
    alive(demo)
    obs = demo["observer"]
    _select(page, "Mode", "FRBT")
    assert wait_for(lambda: obs.settings().mode == "frbt", 10), obs.settings()
    assert wait_for(lambda: obs.states["leader"].servo == ["current"], 10), "leader not in current mode"
    assert wait_for(lambda: "xm430_pair · FRBT" in page.content(), 10), "the title does not show the mode"
    _select(page, "Mode", "IGBT")
    assert wait_for(lambda: obs.settings().mode == "igbt", 10), obs.settings()


def test_stop_button_holds_both_arms_and_release_resumes(page, demo):
    without_3d(page)
    alive(demo)
    obs = demo["observer"]
    page.get_by_role("button", name="STOP", exact=True).click()
    assert wait_for(lambda: obs.states["leader"].holding and obs.states["follower"].holding, 10), (
        obs.states["leader"].hold_reason,
        obs.states["follower"].hold_reason,
    )
    assert obs.settings().stopped
    assert wait_for(lambda: "STOPPED" in page.content(), 5), "the page does not show the stop"
    page.get_by_role("button", name="Release stop").click()
    assert wait_for(lambda: not obs.settings().stopped, 10)
    assert wait_for(lambda: not obs.states["follower"].holding, 10), obs.states["follower"].hold_reason


def test_traces_change_over_time_and_status_shows_the_processes(page, demo):
    without_3d(page)
    alive(demo)
    demo["observer"].push("leader", [0.08])  # the leader moves: currents and positions change
    try:
        chart = page.locator(".uplot").first
        chart.wait_for(timeout=10_000)
        first = _png(chart.screenshot())
        time.sleep(2.0)
        second = _png(chart.screenshot(path=str(ARTIFACTS / "ui_traces.png")))
    finally:
        demo["observer"].push("leader", [0.0])
    assert first.shape == second.shape
    changed = float(np.mean(np.any(first != second, axis=-1)))
    assert changed > 0.01, f"only {changed:.1%} of the chart's pixels changed in 2 s"
    alive(demo)
    names = ("leader alive", "follower alive", "coordinator alive", "ui alive")
    ok = wait_for(lambda: all(n in page.content() for n in names), 10)
    html = page.content()
    i = html.find("alive")
    assert ok, f"status does not show all of {names}: ...{html[max(0, i - 300) : i + 900]}"


CHARTS_JS = """() => Object.values((window.__viserTestpoints || {}).uplots || {})
    .map((r) => r.chart).filter((u) => u.root.isConnected && u.series[0].class === "igbt-trace-x")
    .map((u) => ({title: u.root.querySelector(".u-title").textContent, min: u.scales.x.min, max: u.scales.x.max,
                  n: u.data[0].length, last: Array.from(u.data[1].slice(-3))}))"""


def test_traces_two_charts_live_legend_synced_zoom_pause_and_csv(page, demo):
    """Issue 18 part 3: currents and positions on two charts that share the time axis, legend values
    without hovering, line-style markers, drag-to-zoom on both, Pause, and a CSV download."""
    without_3d(page)
    alive(demo)
    page.get_by_role("tab", name="Live").click()
    demo["observer"].push("leader", [0.08])
    try:
        page.locator(".uplot").nth(1).wait_for(timeout=30_000)
        page.mouse.move(5, 5)  # off the charts
        assert wait_for(lambda: len(page.evaluate(CHARTS_JS)) == 2, 15), page.evaluate(CHARTS_JS)
        titles = sorted(c["title"] for c in page.evaluate(CHARTS_JS))
        assert titles == ["Currents (A) and the IGBT gate", "Positions (rad)"]
        values_js = "() => [...document.querySelectorAll('.u-legend .u-series:not(.igbt-nolegend) .u-value')]"
        values_js += ".map((e) => e.textContent)"
        assert wait_for(lambda: all(v not in ("", "--") for v in page.evaluate(values_js)), 15), page.evaluate(
            values_js
        )
        styles = page.evaluate(
            "() => [...document.querySelectorAll('.u-legend .u-series[class*=igbt-] .u-marker')]"
            ".map((m) => getComputedStyle(m).borderBottomStyle)"
        )
        assert {"solid", "dashed", "dotted"} <= set(styles), styles
        over = page.locator(".uplot .u-over").first
        box = over.bounding_box()
        y = box["y"] + box["height"] / 2
        page.mouse.move(box["x"] + box["width"] * 0.5, y)
        page.mouse.down()
        page.mouse.move(box["x"] + box["width"] * 0.9, y, steps=6)
        page.mouse.up()

        def zoomed_in(charts) -> bool:
            return all(-6.0 < c["min"] < -4.0 and c["max"] < -0.5 for c in charts)

        assert wait_for(lambda: zoomed_in(page.evaluate(CHARTS_JS)), 10), page.evaluate(CHARTS_JS)
        zoomed = page.evaluate(CHARTS_JS)
        assert zoomed[0]["min"] == zoomed[1]["min"] and zoomed[0]["max"] == zoomed[1]["max"], zoomed
        over.dblclick(position={"x": box["width"] / 2, "y": box["height"] / 2})
        assert wait_for(lambda: all((c["min"], c["max"]) == (-10, 0) for c in page.evaluate(CHARTS_JS)), 10), (
            page.evaluate(CHARTS_JS)
        )
        page.get_by_role("button", name="Pause", exact=True).click()
        page.get_by_role("button", name="Resume", exact=True).wait_for(timeout=15_000)
        frozen = page.evaluate(CHARTS_JS)
        time.sleep(1.5)  # several trace pushes would have arrived
        assert page.evaluate(CHARTS_JS) == frozen, "Pause did not freeze the charts"
        with page.expect_download(timeout=30_000) as download:
            page.get_by_role("button", name="CSV", exact=True).click()
        rows = Path(download.value.path()).read_text().splitlines()
        assert download.value.suggested_filename.endswith(".csv")
        assert rows[0].startswith("t_s,joint1/leader_current_a,"), rows[0]
        assert len(rows) > 50 and float(rows[-1].split(",")[0]) == 0.0
        page.locator(".uplot").nth(1).screenshot(path=str(ARTIFACTS / "ui_traces_positions.png"))
        page.get_by_role("button", name="Resume", exact=True).click()
        page.get_by_role("button", name="Pause", exact=True).wait_for(timeout=15_000)
    finally:
        demo["observer"].push("leader", [0.0])
    alive(demo)


def test_the_link_tab_shows_every_process_link(page, demo):
    without_3d(page)
    alive(demo)
    page.get_by_role("tab", name="Link").click()
    shown = wait_for(lambda: all(t in page.content() for t in ("round trip", "<b>follower</b>", "<b>leader</b>")), 15)
    html = page.content()
    i = html.find("round trip")
    assert shown, f"the link tab shows no table of the processes: ...{html[max(0, i - 200) : i + 1200]}"
    assert "link ok" in html, "one host on loopback: no link warning expected"
    page.get_by_role("tab", name="Live").click()


@pytest.mark.xfail(
    reason="open bug (CHANGELOG Known gaps): on this 2-core machine a click in the recording panel (Record, "
    "Save & next) can wait 60 s in Playwright; after the page's own load was cut (issue 18 part 1) it still "
    "failed 3 of 3 alone at a load average of 10-12 from other work (chromium at nice +10 is starved)",
    strict=False,
)
def test_the_recording_panel_records_and_saves_an_episode(page, demo):
    """`igbt demo --record DS` runs a recorder; the panel's Record and Save buttons drive it."""
    from server.recording.dataset import open_dataset

    without_3d(page)
    alive(demo)
    assert wait_for(lambda: "IDLE" in page.content(), 60), "the recording banner does not show the recorder"
    page.get_by_role("button", name="Record", exact=True).click()
    assert wait_for(lambda: "RECORDING" in page.content() and "REC" in page.title() + page.content(), 15)
    time.sleep(1.5)
    page.get_by_role("button", name="Save & next").click()
    assert wait_for(lambda: "saved episode 0" in page.content(), 20), "the banner never said the episode was saved"
    ds = open_dataset(demo["dataset"])
    assert ds.num_episodes == 1 and ds.num_frames > 30
    assert ds.episodes[0]["tasks"] == ["browser test"] or "browser test" in str(ds.episodes[0])
    page.get_by_role("button", name="Stop", exact=True).click()  # out of the reset period: idle
    assert wait_for(lambda: "IDLE" in page.content(), 15)
