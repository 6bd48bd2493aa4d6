"""`igbt replay`: the episode model, the replay page in headless chromium, and driving the follower.

(1) a dataset written with DatasetWriter in the xm430_pair rig's feature layout -> the model
    returns the recorded poses, traces, actions and camera frames;
(2) the replay page in real headless chromium: a canvas, a camera image, and the time slider
    moves the arm (read back on the viser server side);
(3) router + the follower's agent on its emulated bus + ``replay --drive`` of a recorded sine:
    the emulated follower's world position follows the recorded action.
End to end from `igbt record` to the replay: tests/test_recording_replay_e2e.py.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from agents.config import load_rig
from server.recording import replay_cli
from server.recording.dataset import DatasetError, DatasetWriter, open_dataset
from server.recording.features import rig_layout
from server.recording.replay_model import EpisodeModel, load_episode, rig_for

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "xm430_pair.toml"
FPS = 50
CAM_HW = (240, 320)
SINE_AMP_RAD, SINE_HZ = 0.35, 0.4


def sine_q(t: np.ndarray | float) -> np.ndarray | float:
    """Within the follower's limits and short of its obstacle (0.8 rad)."""
    return SINE_AMP_RAD * np.sin(2 * np.pi * SINE_HZ * np.asarray(t))


def camera_image(i: int) -> np.ndarray:
    h, w = CAM_HW
    img = np.zeros((h, w, 3), dtype=np.uint8)
    img[..., 1] = 60
    c = (4 * i) % (w - 40)
    img[80:160, c:c + 40] = (250, 40, 40)
    return img


def frame(layout, i: int, camera: bool) -> dict[str, np.ndarray]:
    """Frame ``i``: the follower follows the sine ``action`` 20 ms late; the leader leads by 20 ms."""
    t = i / FPS
    f = {k: np.zeros(v.shape, dtype=np.float32) for k, v in layout.features.items() if not v.is_video}
    f["action"][0] = sine_q(t)
    f["observation.state"][0] = sine_q(t - 0.02)
    f["observation.leader.state"][0] = sine_q(t + 0.02)
    f["observation.effort"][0] = 0.2 * np.cos(2 * np.pi * SINE_HZ * t)
    f["observation.leader.effort"][0] = -0.1 * np.cos(2 * np.pi * SINE_HZ * t)
    f["observation.gate"][0] = 0.05 + 0.01 * i
    f["observation.feedforward"][0] = 0.01
    f["observation.mode"][0] = 2
    if camera:
        f["observation.images.scene"] = camera_image(i)
    return f


def write_dataset(root: Path, seconds: float, camera: bool, config: Path = CONFIG) -> Path:
    rig = load_rig(config)
    layout = rig_layout(rig, camera_shapes={"scene": CAM_HW} if camera else {})
    with DatasetWriter.create(root, repo_id="local/replay", fps=FPS, features=layout.features,
                              robot_type=rig.name, metadata={"rig": rig.name, "config": str(config)}) as w:
        w.begin_episode(task="follow the sine", metadata={"mode": "igbt"})
        for i in range(int(seconds * FPS)):
            w.add_frame(frame(layout, i, camera), timestamp_s=i / FPS)
        w.end_episode(success=True, notes="synthetic")
    return root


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
    np.testing.assert_allclose(poses["follower"].goal_position_rad, [sine_q(t)], atol=1e-6)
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


# ---------------------------------------------------------------------------------- (3) drive
DRIVE_S = 6.0


def cosine_q(t):
    """Starts 0.3 rad from the follower's rest (beyond its 0.15 rad start tolerance): the agent ramps."""
    return 0.3 * np.cos(2 * np.pi * SINE_HZ * np.asarray(t))


def write_drive_dataset(root: Path, config: Path) -> Path:
    rig = load_rig(config)
    layout = rig_layout(rig, camera_shapes={})
    with DatasetWriter.create(root, repo_id="local/drive", fps=FPS, features=layout.features, robot_type=rig.name,
                              metadata={"rig": rig.name, "config": str(config)}) as w:
        w.begin_episode(task="drive the cosine", metadata={"mode": "igbt"})
        for i in range(int(DRIVE_S * FPS)):
            f = frame(layout, i, camera=False)
            f["action"][0] = cosine_q(i / FPS)
            w.add_frame(f, timestamp_s=i / FPS)
        w.end_episode(success=True)
    return root


@pytest.fixture(scope="module")
def follower_rig(tmp_path_factory):
    """Router + the follower's emulated bus (a thread) + the follower's agent (a process); no coordinator."""
    from rig_runner import RigRun, free_tcp_port
    from ui_rig import lenient_config

    from agents.sim.serve_arm import ServeArmConfig, serve
    from agents.zenoh_session import ZenohConfig

    folder = tmp_path_factory.mktemp("rig")
    config = lenient_config(CONFIG, folder, rate_hz=250.0)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    run = RigRun(config, endpoint)
    try:
        run.start_router()
        link = str(folder / "follower.pty")
        up = threading.Event()
        cfg = ServeArmConfig(rig=run.rig, arm="follower", link=link,
                             zenoh=ZenohConfig(mode="client", connect=(endpoint,)))
        t = threading.Thread(target=serve, args=(cfg, run._stop, lambda *_: up.set()), daemon=True)
        t.start()
        assert up.wait(15), "the follower's emulated bus did not come up"
        run._threads.append(t)
        run.links["follower"] = link
        run.start_agent("follower")
        yield {"run": run, "config": config, "endpoint": endpoint,
               "dataset": write_drive_dataset(folder / "ds", config)}
    finally:
        run.__exit__()


def _session(endpoint: str):
    from agents.zenoh_session import ZenohConfig, open_session

    return open_session(ZenohConfig(mode="client", connect=(endpoint,)))


@pytest.mark.slow
def test_drive_moves_the_emulated_follower_along_the_recorded_action(follower_rig) -> None:
    from agents import messages as wire
    from server.recording.replay_drive import DriveOptions, FollowerDrive

    model = EpisodeModel(open_dataset(follower_rig["dataset"]), 0, load_rig(follower_rig["config"]))
    session = _session(follower_rig["endpoint"])
    worlds: list[tuple[int, float]] = []
    dec = wire.WireDecoder(wire.SimWorldState)

    def on_world(s):
        m = dec.try_decode(s.payload.to_bytes())
        if m is not None:
            worlds.append((m.stamp_ns, m.q_rad[0]))  # the emulator's clock at its physics snapshot

    sub = session.declare_subscriber(wire.key(model.rig.name, "follower", "sim", "world"), on_world)
    drive = FollowerDrive(model, session, DriveOptions(), log=print)
    try:
        notes = drive.preflight()
        assert any("emulated" in n for n in notes), notes
        assert any("ramps" in n for n in notes), notes  # 0.3 rad from the first frame
        res = drive.run()
    finally:
        sub.undeclare()
        drive.close()
        session.close()
    assert res.stopped_early == "" and res.frames >= model.n - 5, res
    assert res.ramp_s > 0.3, "the agent should have ramped to the first frame (0.3 rad away)"
    sent_ns = np.array([s for s, _ in res.sent], dtype=float)
    sent_t = np.array([i for _, i in res.sent], dtype=float) / FPS
    w = np.array(worlds)
    inside = (w[:, 0] > sent_ns[0] + 0.5e9) & (w[:, 0] < sent_ns[-1])
    assert inside.sum() > 100, f"only {inside.sum()} world samples during the episode"
    t_ep = np.interp(w[inside, 0], sent_ns, sent_t)
    err = w[inside, 1] - cosine_q(t_ep)
    rms = float(np.sqrt(np.mean(err ** 2)))
    print(f"drive tracking: RMS {rms:.4f} rad, max {np.abs(err).max():.4f} rad over {inside.sum()} samples, "
          f"ramp {res.ramp_s:.2f} s, holds {res.holds}")
    assert rms < 0.05, f"the follower did not follow the recorded action: RMS {rms:.3f} rad"
    # After the drive the agent's deadman holds the follower at the last frame.
    time.sleep(0.3)
    assert abs(w[-1, 1] - cosine_q(model.duration_s)) < 0.08

    session = _session(follower_rig["endpoint"])
    try:
        got = []
        dec_s = wire.WireDecoder(wire.ArmState)
        sub = session.declare_subscriber(wire.key(model.rig.name, "follower", "state"),
                                         lambda s: got.append(dec_s.try_decode(s.payload.to_bytes())))
        time.sleep(0.5)
        sub.undeclare()
    finally:
        session.close()
    assert got and got[-1].holding and "deadman" in got[-1].hold_reason, got[-1] if got else None


def _fake_rig_model(follower_rig, name: str) -> EpisodeModel:
    import msgspec

    rig = msgspec.structs.replace(load_rig(follower_rig["config"]), name=name)
    return EpisodeModel(open_dataset(follower_rig["dataset"]), 0, rig)


def _state(seq: int, q: float) -> bytes:
    from agents import messages as wire

    return wire.encode(wire.ArmState(seq=seq, stamp_ns=time.time_ns(), arm="follower", q_rad=[q], dq_rad_s=[0.0],
                                     current_a=[0.0], hardware_error=[0], operating_mode=[5], torque_on=[True],
                                     goal_position_rad=[q], goal_current_a=[2.0], holding=True,
                                     hold_reason="no command received yet"))


@pytest.mark.slow
def test_drive_refuses_a_real_arm_a_running_coordinator_and_other_commanders(follower_rig) -> None:
    """A fake follower (an ArmState publisher, no emulator behind it) on a rig of its own name."""
    from agents import messages as wire
    from server.recording.replay_drive import DriveOptions, DriveRefused, FollowerDrive

    model = _fake_rig_model(follower_rig, "fakerig")
    session = _session(follower_rig["endpoint"])
    stop = threading.Event()
    pub = session.declare_publisher(wire.key("fakerig", "follower", "state"))

    def publish_states():
        k = 0
        while not stop.wait(0.01):
            k += 1
            pub.put(_state(k, 0.3))

    t = threading.Thread(target=publish_states, daemon=True)
    t.start()
    drives = []

    def drive(**kw):
        d = FollowerDrive(model, session, DriveOptions(**kw), log=print)
        drives.append(d)
        return d

    try:
        with pytest.raises(DriveRefused, match="real arm.*--real"):
            drive().preflight()
        notes = drive(real=True).preflight()
        assert any("REAL" in n for n in notes), notes
        token = session.liveliness().declare_token(wire.key("fakerig", "alive", "coordinator"))
        try:
            with pytest.raises(DriveRefused, match="coordinator is running.*stop it first"):
                drive(real=True).preflight()
        finally:
            token.undeclare()
        time.sleep(0.2)
        cmd_pub = session.declare_publisher(wire.key("fakerig", "follower", "command"))
        other = threading.Thread(target=lambda: [cmd_pub.put(wire.encode(wire.ArmCommand(
            seq=k + 1, stamp_ns=time.time_ns(), arm="follower", operating_mode=5, goal_position_rad=[0.0],
            goal_current_a=[1.0]))) or time.sleep(0.02) for k in range(60)], daemon=True)
        other.start()
        with pytest.raises(DriveRefused, match="someone else publishes commands"):
            drive(real=True).preflight()
        other.join()
        cmd_pub.undeclare()
        with pytest.raises(DriveRefused, match="speed"):
            drive(speed=10.0)
    finally:
        stop.set()
        t.join()
        for d in drives:
            d.close()
        pub.undeclare()
        session.close()


@pytest.mark.slow
def test_drive_without_an_agent_says_to_start_it(follower_rig) -> None:
    from server.recording.replay_drive import DriveOptions, DriveRefused, FollowerDrive

    session = _session(follower_rig["endpoint"])
    d = FollowerDrive(_fake_rig_model(follower_rig, "nobody"), session, DriveOptions(state_timeout_s=1.0))
    try:
        with pytest.raises(DriveRefused, match="no state from follower 'follower'.*igbt agent"):
            d.preflight()
    finally:
        d.close()
        session.close()


@pytest.mark.slow
def test_after_a_replay_a_new_coordinator_counting_from_1_commands_the_follower(follower_rig) -> None:
    """The drive's sequence numbers start at the wall clock (above any coordinator's counter); the
    agent takes a lower ``seq`` again once the previous sender has been silent for a second."""
    from agents import messages as wire
    from server.recording.replay_drive import DriveOptions, FollowerDrive

    model = EpisodeModel(open_dataset(follower_rig["dataset"]), 0, load_rig(follower_rig["config"]))
    session = _session(follower_rig["endpoint"])
    got: list[wire.ArmState] = []
    dec = wire.WireDecoder(wire.ArmState)
    sub = session.declare_subscriber(wire.key(model.rig.name, "follower", "state"),
                                     lambda s: got.append(dec.try_decode(s.payload.to_bytes())))
    d = FollowerDrive(model, session, DriveOptions(speed=4.0))
    try:
        d.preflight()
        assert d.run().stopped_early == ""
        time.sleep(1.3)
        pub = session.declare_publisher(wire.key(model.rig.name, "follower", "command"))
        q = got[-1].q_rad[0]
        for k in range(1, 60):
            pub.put(wire.encode(wire.ArmCommand(seq=k, stamp_ns=time.time_ns(), arm="follower", operating_mode=5,
                                                goal_position_rad=[q], goal_current_a=[2.0])))
            time.sleep(0.01)
        pub.undeclare()
        applied = [s.command_seq for s in got[-30:] if s is not None]
    finally:
        sub.undeclare()
        d.close()
        session.close()
    assert max(applied) > 0 and max(applied) < 60, f"the agent ignored the new sender's commands: {applied}"


def test_a_bimanual_rig_poses_each_arm_from_its_own_slice(tmp_path: Path) -> None:
    aloha = ROOT / "configs" / "aloha.toml"
    rig = load_rig(aloha)
    layout = rig_layout(rig, camera_shapes={})
    root = tmp_path / "aloha"
    with DatasetWriter.create(root, repo_id="local/aloha", fps=FPS, features=layout.features, robot_type=rig.name,
                              metadata={"rig": rig.name, "config": str(aloha)}) as w:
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


@pytest.mark.slow
def test_igbt_replay_drive_command_serves_the_page_and_drives(follower_rig, capsys) -> None:
    from rig_runner import free_tcp_port

    lines: list[str] = []
    cfg = replay_cli.ReplayConfig(dataset=str(follower_rig["dataset"]), episode=0, port=free_tcp_port(), drive=True,
                                  speed=4.0, router=(follower_rig["endpoint"],), keep_open=False)
    assert replay_cli.main(cfg, log=lines.append) == 0
    text = "\n".join(lines)
    assert "drive the cosine" in text and "page at http://127.0.0.1:" in text, text
    assert "follower: emulated" in text and "drive episode done" in text, text


def test_igbt_replay_refuses_a_missing_episode_with_the_info_command(dataset: Path, capsys) -> None:
    from server.cli import main as igbt

    assert igbt(["replay", "--dataset", str(dataset), "--episode", "5", "--no-ui"]) == 1
    err = capsys.readouterr().err
    assert "episode 5" in err and "igbt dataset info" in err, err

