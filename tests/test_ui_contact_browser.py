"""The contact arrow and the gate discs in a real browser (issue 18 part 4).

The OpenMANIPULATOR-X rig on emulated buses as in tests/test_contact_emulated.py (real agents,
coordinator and router processes, `igbt emulate` per arm), the UI (server.ui.app.UiApp) in this
process on its own Zenoh session, and Debian's headless chromium through Playwright
(tests/support/chromium.py). The UI's virtual operator (its drag handle on the leader) pulls the
follower's tip onto the block; the page
must then draw the estimated tip force (crimson), the emulator's true force (green) and the
leader's gate discs. The canvas is saved as test-artifacts/ui_contact.png (the README's
web_assets/contact.png is a copy of one).
"""

from __future__ import annotations

import io
import os
import time
from pathlib import Path

import numpy as np
import pytest
from chromium import CHROMIUM, launch
from rig_runner import free_tcp_port
from test_contact_emulated import config_for, start_rig

from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import wait_for
from server.ui.app import UiApp, UiOptions
from server.ui.contact_view import ESTIMATE_RGB, TRUTH_RGB

ROOT = Path(__file__).resolve().parent.parent
ARTIFACTS = ROOT / "test-artifacts"

pytestmark = [pytest.mark.slow, pytest.mark.system]

if not os.path.exists(CHROMIUM):
    pytest.skip(f"{CHROMIUM} is absent: `sudo scripts/install_test_deps.sh` installs it", allow_module_level=True)
sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright (the test extra)")


DRAG_TO_M = np.array([0.26, 0.0, 0.22])
"""Where the drag pulls the leader's end effector (its base frame): 8 cm below the top of the block
that stands in front of the follower (configs/openmanipulator_x.toml)."""


def _png(data: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(data)).convert("RGB")).astype(int)


def _near(img: np.ndarray, rgb: tuple[float, float, float], tol: int = 45) -> int:
    """Pixels within ``tol`` of a colour (shading varies it) in every channel."""
    target = np.array([int(255 * c) for c in rgb])
    return int((np.abs(img - target).max(axis=2) < tol).sum())


def open_page(browser, url: str):
    """The page, loaded up to its STOP button. Readiness waits, not timing goals: beside the rig's
    processes on this loaded 2-core machine SwiftShader sometimes loses its WebGL context while
    the page starts ("THREE.WebGLRenderer: Context Lost", a blank page that never recovers); a
    fresh page then loads."""
    for attempt in (1, 2):
        page = browser.new_page(viewport={"width": 1600, "height": 900})
        page.set_default_timeout(60_000)
        page.goto(url)
        try:
            page.get_by_role("button", name="STOP", exact=True).wait_for(timeout=120_000)
            # A lost context leaves a canvas of zero size.
            page.wait_for_function(
                "() => { const c = document.querySelector('canvas'); return c && c.width > 0; }", timeout=60_000
            )
            return page
        except sync_api.TimeoutError:
            print(f"page load attempt {attempt}: no STOP button after 120 s")
            page.close()
    raise AssertionError("the page never loaded (2 attempts)")


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    run = start_rig(config_for(tmp_path_factory.mktemp("contact-ui")))
    yield run
    run.__exit__()


@pytest.mark.xfail(
    strict=False,
    reason="open (CHANGELOG Known gaps): never passed whole on this 2-core machine; the contact and both "
    "arrows showed in two runs at load 16-29, but the true force's green arrow was not found in the picture, "
    "and other runs never loaded the page (SwiftShader beside the rig)",
)
def test_the_contact_arrow_shows_in_the_page(rig):
    session = open_session(ZenohConfig(mode="client", connect=(rig.endpoint,)))
    app = UiApp(rig.rig, session, UiOptions(port=free_tcp_port()))
    try:
        # A close view of both arms from the front (the README's picture); set before the page loads.
        follower = np.array(app.scene.placement_of("follower").xyz_m)
        leader = np.array(app.scene.placement_of("leader").xyz_m)
        center = 0.4 * leader + 0.6 * follower + np.array([0.15, 0.0, 0.20])
        cam = app.server.initial_camera
        cam.look_at = center
        cam.position = center + np.array([0.55, -0.12, 0.14])
        with sync_api.sync_playwright() as p:
            browser = launch(p)
            page = open_page(browser, app.url)
            canvas = page.locator("canvas").first
            canvas.wait_for(timeout=120_000)
            # viser's "Software WebGL rendering detected" notice would cover the picture.
            page.add_style_tag(
                content=".mantine-Notification-root, .mantine-Notifications-root { display: none !important; }"
            )
            # The operator drags the leader's handle (server/ui/operator.py, as a user's drag does) to
            # a point inside the follower's block: the follower's gripper tip comes down on its top.
            op = app.operators[0]
            assert wait_for(lambda: op.visible, 10.0), "the leader's virtual operator never appeared"
            op.drag_to(DRAG_TO_M)
            obs = rig.observer
            assert wait_for(
                lambda: (
                    obs.worlds["follower"].contact_frame == "ee_link"
                    and bool(np.linalg.norm(obs.worlds["follower"].contact_force_n) > 0.5)
                ),
                15.0,
            ), f"the follower's tip never pressed on the block: {obs.worlds['follower']}"
            pc = app.contact.pairs["pair"]
            assert wait_for(lambda: pc.estimate.handle.visible and pc.truth.handle.visible, 10.0), (
                f"no arrows: estimate {app.contact.force_n('pair')}, world {obs.worlds['follower']}"
            )
            assert wait_for(lambda: any(app.contact.gate_steps("pair")), 5.0), "no gate disc on the leader"
            time.sleep(5.0)  # the contact settles, and a few frames of software rendering
            ARTIFACTS.mkdir(exist_ok=True)
            # Generous timeouts: a screenshot waits for a frame, which software WebGL beside the rig
            # took more than a minute to deliver on this loaded machine.
            img = _png(canvas.screenshot(path=str(ARTIFACTS / "ui_contact.png"), timeout=240_000))
            browser.close()
        estimate, truth = _near(img, ESTIMATE_RGB), _near(img, TRUTH_RGB)
        print(
            f"contact arrow pixels: estimate {estimate}, truth {truth}; force {app.contact.force_n('pair')} N, "
            f"true {rig.observer.worlds['follower'].contact_force_n} N, gate steps {app.contact.gate_steps('pair')}"
        )
        assert estimate > 30, f"the estimated force's arrow is not drawn ({estimate} crimson pixels)"
        assert truth > 10, f"the true force's arrow is not drawn ({truth} green pixels)"
    finally:
        app.close()
        session.close()
