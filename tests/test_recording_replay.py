"""`igbt replay`: the episode model and the replay page (driving the follower:
tests/test_recording_replay_drive.py; from `igbt record` to the replay: tests/test_recording_replay_e2e.py).

(1) a dataset written with DatasetWriter in the xm430_pair rig's feature layout -> the model
    returns the recorded poses, traces, actions and camera frames;
(2) the replay page in real headless chromium: a canvas, a camera image, and the time slider
    moves the arm (read back on the viser server side).
"""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import viser
from replay_data import CONFIG, FPS, ROOT, SINE_HZ, camera_image, sine_q, write_dataset

from agents.config import load_rig
from server.recording.dataset import DatasetError, DatasetWriter, open_dataset
from server.recording.features import rig_layout
from server.recording.replay_model import EpisodeModel, load_episode, rig_for

pytestmark = pytest.mark.system


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("replay") / "ds", seconds=4.0, camera=True)


# ---------------------------------------------------------------------------------- (1) model
def test_model_returns_the_recorded_poses_actions_and_info(dataset: Path) -> None:
    ds = open_dataset(dataset)
    model, cams = load_episode(ds, 0)
    assert model.rig.name == "xm430_pair" and model.n == 200 and model.fps == FPS
    assert model.duration_s == pytest.approx(199 / FPS)
    i = 73
    t = i / FPS
    poses = model.poses_at(t + 0.004)  # between frames: the nearest one
    np.testing.assert_allclose(poses["follower"].q_rad, [sine_q(t - 0.02)], atol=1e-6)
    goal = poses["follower"].goal_position_rad
    assert goal is not None
    np.testing.assert_allclose(goal, [sine_q(t)], atol=1e-6)
    np.testing.assert_allclose(poses["leader"].q_rad, [sine_q(t + 0.02)], atol=1e-6)
    assert poses["leader"].goal_position_rad is None
    assert model.index_at(-1.0) == 0 and model.index_at(99.0) == 199 and model.index_at(t + 0.011) == i + 1
    np.testing.assert_allclose(model.actions(i)["follower"], [sine_q(t)], atol=1e-6)
    np.testing.assert_allclose(model.follower_path("follower")[:, 0], sine_q(np.arange(200) / FPS), atol=1e-6)
    info = model.info
    assert (info.task, info.success, info.mode, info.length, info.fps) == ("follow the sine", True, "igbt", 200, 50)
    assert "follow the sine" in info.markdown() and "IGBT" in info.markdown()
    assert model.mode_at(1.0) == "igbt"
    assert [c.name for c in cams] == ["scene"]


def test_model_trace_window_holds_the_recorded_currents_and_a_cursor(dataset: Path) -> None:
    model = EpisodeModel(open_dataset(dataset), 0, load_rig(CONFIG))
    assert model.joint_choices() == {"joint1": ("pair", 0)}
    t = 2.0
    x, gp, gm, il, ifff, ql, qf, cur = model.trace_window("pair", 0, t, half_window_s=1.0)
    assert len(x) == 101 + 2 and np.all(np.diff(x) >= 0) and x[0] == pytest.approx(-1.0)
    k = int(np.flatnonzero(~np.isnan(cur))[0])
    assert x[k] == x[k + 1] == 0.0 and (cur[k], cur[k + 1]) == (0.0, 1.0)
    assert np.isnan(cur).sum() == len(x) - 2
    i = 100  # frame at t = 2.0 s sits just after the cursor
    np.testing.assert_allclose(gp[k + 2], 0.05 + 0.01 * i, rtol=1e-5)
    np.testing.assert_allclose(gm, -gp)
    np.testing.assert_allclose(il[k + 2], -0.1 * np.cos(2 * np.pi * SINE_HZ * 2.0), atol=1e-6)
    np.testing.assert_allclose(ifff[k + 2], 0.2 * np.cos(2 * np.pi * SINE_HZ * 2.0) - 0.01, atol=1e-6)
    np.testing.assert_allclose(qf[k + 2], sine_q(2.0 - 0.02), atol=1e-6)
    np.testing.assert_allclose(ql[k + 2], sine_q(2.0 + 0.02), atol=1e-6)
    # At the edges the window is cut to the episode.
    x0 = model.trace_window("pair", 0, 0.0, half_window_s=1.0)[0]
    assert x0[0] == 0.0 and x0[-1] == pytest.approx(1.0)


def test_camera_frames_decode_to_the_nearest_recorded_image(dataset: Path) -> None:
    ds = open_dataset(dataset)
    _, (cam,) = load_episode(ds, 0)
    cam.load()
    assert cam.error == "" and len(cam) == 200 and cam.shape == (240, 320, 3)
    for i in (0, 57, 199):
        img = cam.frame_at(i / FPS + 0.003)
        assert img is not None
        want = camera_image(i)
        red = (img[..., 0] > 180) & (img[..., 1] < 110)
        want_red = want[..., 0] > 200
        overlap = (red & want_red).sum() / want_red.sum()
        assert overlap > 0.8, f"frame {i}: only {overlap:.0%} of the red square where it was recorded"
    assert cam.memory_bytes < 200 * 30_000  # kept as JPEG, not raw (230 KB a frame)


def test_a_dataset_of_another_layout_is_refused_with_what_to_do(tmp_path: Path) -> None:
    koch = ROOT / "configs" / "koch.toml"
    root = write_dataset(tmp_path / "koch", seconds=0.2, camera=False, config=koch)
    ds = open_dataset(root)
    assert rig_for(ds).name == load_rig(koch).name
    with pytest.raises(DatasetError, match="--config"):
        EpisodeModel(ds, 0, load_rig(CONFIG))
    with pytest.raises(DatasetError, match="episode 3"):
        EpisodeModel(ds, 3, load_rig(koch))


# ---------------------------------------------------------------------------------- (2) the page
def link_wxyz(app, arm: str) -> np.ndarray:
    """The server-side rotation of every joint frame of ``arm``'s URDF in the scene."""
    return np.array([f.wxyz for f in app.scene.arms[arm].view._joint_frames])


@pytest.fixture(scope="module")
def app(dataset: Path):
    from rig_runner import free_tcp_port

    from server.recording.replay_ui import ReplayApp, ReplayOptions

    model, cams = load_episode(open_dataset(dataset), 0)
    for c in cams:
        c.load()
    a = ReplayApp(model, cams, ReplayOptions(port=free_tcp_port()))
    yield a
    a.close()


def test_seeking_poses_the_arms_and_the_ghost_at_the_recorded_positions(app) -> None:
    model = app.model
    for t in (0.6, 1.9):
        app.seek(t)
        app._render()
        view = app.scene.arms["follower"]
        np.testing.assert_allclose(view.urdf.cfg[view.index[0]], sine_q(round(t * FPS) / FPS - 0.02), atol=1e-4)
        np.testing.assert_allclose(view.ghost._urdf.cfg[view.index[0]], sine_q(round(t * FPS) / FPS), atol=1e-4)
        leader = app.scene.arms["leader"]
        np.testing.assert_allclose(leader.urdf.cfg[leader.index[0]], sine_q(round(t * FPS) / FPS + 0.02), atol=1e-4)
        assert app.slider.value == pytest.approx(round(t * FPS) / FPS)
        x = app.chart.data[0]
        assert x.min() >= -app.options.half_window_s - 1e-9 and 0.0 in x
    assert model.index_at(app.timeline.t_s) == round(1.9 * FPS)


def test_play_advances_the_time_and_stops_at_the_end(app) -> None:
    app.seek(app.model.duration_s - 0.3)
    app.toggle()
    assert app.timeline.playing
    time.sleep(0.8)
    assert not app.timeline.playing and app.timeline.t_s == pytest.approx(app.model.duration_s)
    app.toggle()  # at the end, play starts again from 0
    assert app.timeline.playing and app.timeline.t_s < 0.5
    app.toggle()
    assert not app.timeline.playing


def test_the_timeline_plays_pauses_and_a_seek_while_playing_goes_on_from_there() -> None:
    from server.recording.replay_ui import Timeline

    tl = Timeline(4.0, hold_s=1.0)
    assert tl.slider_free(0.0), "nobody has touched the slider yet"
    assert tl.toggle() and tl.playing
    assert tl.advance(1.0) == pytest.approx(1.0)
    tl.user_seek(3.0, now_s=100.0)  # typed while playing
    assert tl.playing and tl.t_s == 3.0
    assert tl.advance(0.5) == pytest.approx(3.5), "the player goes on from the typed time"
    assert not tl.slider_free(100.5) and tl.slider_free(101.0)
    assert not tl.toggle()
    assert tl.advance(1.0) == pytest.approx(3.5), "paused: the time stands"
    tl.user_seek(-2.0, now_s=102.0)
    assert tl.t_s == 0.0 and not tl.playing, "a seek while paused stays paused (and is clipped)"
    tl.seek(3.9)
    tl.toggle()
    assert tl.advance(1.0) == pytest.approx(4.0) and not tl.playing, "stops at the end"
    assert tl.toggle() and tl.t_s == 0.0, "play at the end starts again from 0"


def test_the_play_button_turns_into_pause_while_playing_and_back(app) -> None:
    assert app.play.label == "Play" and not app.timeline.playing
    try:
        app.seek(0.0)
        app.toggle()
        assert app.play.label == "Pause" and app.play.icon == viser.Icon.PLAYER_PAUSE
        app.toggle()
        assert app.play.label == "Play" and app.play.icon == viser.Icon.PLAYER_PLAY
        app.seek(app.model.duration_s)
        app.toggle()  # from the end: plays from 0
        assert app.play.label == "Pause"
        app.timeline.seek(app.model.duration_s)
        app.timeline.advance(0.1)  # the player reaches the end by itself
        app._render()
        assert not app.timeline.playing and app.play.label == "Play"
    finally:
        if app.timeline.playing:
            app.toggle()


def test_a_time_set_on_the_slider_while_playing_is_a_seek_the_player_goes_on_from(app) -> None:
    tl = app.timeline
    hold, speed = tl.hold_s, tl.speed
    tl.hold_s, tl.speed = 1e6, 0.01  # the user's value holds however slow this machine is
    try:
        app.seek(0.4)
        app._render()
        app.toggle()
        # The user's value lands in the slider as viser stores it (before its callback runs): the
        # next render seeks there and does not write the player's time over it.
        app.slider._impl.value = 2.5
        app._render()
        assert tl.playing and 2.5 <= tl.t_s < 2.6, tl.t_s
        assert app.slider.value == 2.5, "the player overwrote the time being typed"
        tl.advance(20.0)  # 0.2 s of episode time later: the player went on from 2.5
        assert tl.t_s == pytest.approx(2.7, abs=0.05)
        # The slider's callback, as viser runs it for a client's change.
        app.slider._impl.value = 1.2
        asyncio.run(app._on_slider(SimpleNamespace(client=object())))
        assert tl.playing and 1.2 <= tl.t_s < 1.3, tl.t_s
        app._render()
        assert app.slider.value == 1.2 and 1.2 <= tl.t_s < 1.3, "the render seeked a second time"
        tl.hold_s = 0.0  # the hold is over: the slider follows the player again
        tl.advance(30.0)
        app._render()
        assert app.slider.value == pytest.approx(round(tl.t_s * FPS) / FPS, abs=1.0 / FPS)
        assert app.slider.value > 1.25
    finally:
        tl.hold_s, tl.speed = hold, speed
        if tl.playing:
            app.toggle()


def test_while_driving_the_page_follows_the_drive_clock_and_locks_its_controls(dataset: Path) -> None:
    from rig_runner import free_tcp_port

    from server.recording.replay_ui import ReplayApp, ReplayOptions

    model, _ = load_episode(open_dataset(dataset), 0)
    clock = {"t": 1.3}
    a = ReplayApp(model, [], ReplayOptions(port=free_tcp_port()), clock=lambda: clock["t"])
    try:
        assert a.slider.disabled and a.play.disabled and a.speed.disabled
        a._render()
        assert a.slider.value == pytest.approx(1.3) and "driving the follower" in a.status.content
        clock["t"] = 2.5
        a._render()
        view = a.scene.arms["follower"]
        np.testing.assert_allclose(view.urdf.cfg[view.index[0]], sine_q(2.5 - 0.02), atol=1e-4)
        assert a.timeline.t_s == pytest.approx(2.5)
        a.release_clock()  # the drive is over: the controls are the user's again
        assert not (a.slider.disabled or a.play.disabled or a.speed.disabled)
        a.seek(0.5)
        a._render()
        assert a.slider.value == pytest.approx(0.5) and "paused" in a.status.content
    finally:
        a.close()


@pytest.mark.slow
def test_the_page_in_headless_chromium_has_a_canvas_an_image_and_its_slider_moves_the_arm(app) -> None:
    from chromium import CHROMIUM, launch

    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is absent: `sudo scripts/install_test_deps.sh` installs it")
    sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright (the test extra)")
    app.seek(0.0)
    app._render()
    before = link_wxyz(app, "follower")
    with sync_api.sync_playwright() as p:
        browser = launch(p)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 760})
            page.set_default_timeout(60_000)
            page.goto(app.url)
            page.locator("canvas").first.wait_for(timeout=30_000)
            page.get_by_text("follow the sine").first.wait_for(timeout=30_000)
            img = page.locator("img[src^='blob:'], img[src^='data:image']")
            img.first.wait_for(timeout=30_000)
            assert img.count() >= 1
            slider = page.get_by_role("slider").first
            slider.focus()
            for _ in range(40):  # 40 steps of 1/fps: 0.8 s into the episode
                page.keyboard.press("ArrowRight")
            page.wait_for_timeout(300)
            deadline = time.monotonic() + 40  # software rendering on a busy 2-core machine
            while time.monotonic() < deadline and abs(app.timeline.t_s - 0.8) > 0.01:
                time.sleep(0.1)
            assert app.timeline.t_s == pytest.approx(0.8, abs=0.05), "the slider did not move the time"
            time.sleep(0.3)  # a render tick
            after = link_wxyz(app, "follower")
            assert not np.allclose(before, after, atol=1e-3), "the follower's links did not move"
            view = app.scene.arms["follower"]
            np.testing.assert_allclose(view.urdf.cfg[view.index[0]], sine_q(0.8 - 0.02), atol=1e-3)
            ARTIFACTS = ROOT / "test-artifacts"
            ARTIFACTS.mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "replay_page.png"))
        finally:
            browser.close()


def test_a_bimanual_rig_poses_each_arm_from_its_own_slice(tmp_path: Path) -> None:
    aloha = ROOT / "configs" / "aloha.toml"
    rig = load_rig(aloha)
    layout = rig_layout(rig, camera_shapes={})
    root = tmp_path / "aloha"
    with DatasetWriter.create(
        root,
        repo_id="local/aloha",
        fps=FPS,
        features=layout.features,
        robot_type=rig.name,
        metadata={"rig": rig.name, "config": str(aloha)},
    ) as w:
        w.begin_episode(task="two arms")
        for i in range(10):
            f = {k: np.zeros(v.shape, dtype=np.float32) for k, v in layout.features.items()}
            f["observation.state"][:] = np.arange(layout.n) + i
            f["observation.leader.state"][:] = -np.arange(layout.n) - i
            f["action"][:] = np.arange(layout.n) + 0.5
            w.add_frame(f, timestamp_s=i / FPS)
        w.end_episode()
    model, _ = load_episode(open_dataset(root), 0)
    poses = model.poses_at(3 / FPS)
    for ps in layout.pairs:
        np.testing.assert_allclose(poses[ps.follower].q_rad, np.arange(ps.start, ps.stop) + 3)
        np.testing.assert_allclose(poses[ps.leader].q_rad, -np.arange(ps.start, ps.stop) - 3)
        np.testing.assert_allclose(model.actions(3)[ps.follower], np.arange(ps.start, ps.stop) + 0.5)
    assert set(poses) == set(rig.arms) and len(layout.pairs) == 2
    label = next(iter(model.joint_choices()))
    assert label.startswith("left_") and model.joint_choices()[label] == ("left", 0)


def test_igbt_replay_refuses_a_missing_episode_with_the_info_command(dataset: Path, capsys) -> None:
    from server.cli import main as igbt

    assert igbt(["replay", "--dataset", str(dataset), "--episode", "5", "--no-ui"]) == 1
    err = capsys.readouterr().err
    assert "episode 5" in err and "igbt dataset info" in err, err
