"""The UI's opening camera frames every arm of every shipped rig beside the control panel, at
1280x800 and 1920x1080 (issue 18 part 6): server/ui/framing.py on the scene RigScene builds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import viser
from rig_runner import free_tcp_port

from agents.config import load_rig
from server.ui import framing
from server.ui.scene import RigScene

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = sorted(p for p in (ROOT / "configs").glob("*.toml"))


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    yield s
    s.stop()


def test_every_rig_is_shipped_here():
    assert {p.stem for p in SHIPPED} >= {"xm430_pair", "koch"}, SHIPPED


@pytest.mark.parametrize("config", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_arm_opens_in_view_beside_the_panel_at_both_sizes(server, config):
    scene = RigScene(server, load_rig(config))
    points = scene.arm_points_m()
    cam = server.initial_camera
    assert len(points) == 9 * len(scene.arms) and len(scene.arms) >= 2
    for vp in framing.DESIGN_VIEWPORTS:
        seen = framing.in_view(points, cam.position, cam.look_at, cam.up, vp)
        assert seen.all(), f"{config.stem} at {vp.width_px}x{vp.height_px}: {int((~seen).sum())} points out of view"
    # Not a speck either: on the tighter size the arms fill at least half the uncovered width or height.
    vp = framing.DESIGN_VIEWPORTS[0]
    ndc = framing.project_ndc(points, cam.position, cam.look_at, cam.up, vp.aspect)
    x0, x1, y0, y1 = vp.visible_ndc()
    fill = max(np.ptp(ndc[:, 0]) / (x1 - x0), np.ptp(ndc[:, 1]) / (y1 - y0))
    assert fill > 0.5, f"{config.stem}: the arms fill only {fill:.0%} of the view"


def test_a_point_under_the_panel_or_behind_the_camera_is_not_in_view():
    vp = framing.Viewport(1280, 800)
    position, look_at = np.array([2.0, 0.0, 0.0]), np.zeros(3)
    # Seen from +x looking at the origin (z up), world +y is screen right: y = 1.4 lands under the panel.
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 1.4, 0.0], [3.0, 0.0, 0.0]])
    assert framing.in_view(pts, position, look_at, (0, 0, 1), vp).tolist() == [True, False, False]


def test_frame_fits_the_intersection_of_both_sizes():
    pts = np.random.default_rng(1).uniform(-0.3, 0.3, size=(40, 3))
    position, look_at = framing.frame(pts, (-1.0, 0.2, -0.4))
    for vp in framing.DESIGN_VIEWPORTS:
        assert framing.in_view(pts, position, look_at, (0, 0, 1), vp, margin=0.07).all()
    d = (look_at - position) / np.linalg.norm(look_at - position)
    assert np.allclose(d, np.array([-1.0, 0.2, -0.4]) / np.linalg.norm([-1.0, 0.2, -0.4]))
