"""Cameras for recording: the synthetic renderer of the emulated scene and OpenCV capture.

The synthetic tests project known link points with their own pinhole model and
pinocchio forward kinematics (not the renderer's) and look at the pixels there.
The OpenCV tests have no camera: they write a real video file with
``cv2.VideoWriter`` and open its path as the device (OpenCV's file backend is the
same ``VideoCapture`` API).
"""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path

import cv2
import msgspec
import numpy as np
import pinocchio as pin
import pytest

from agents.config import CameraConfig, load_rig
from agents.errors import ConfigError, IgbtError
from server.recording.cameras import CameraError, CameraFrame, OpenCVCamera, SyntheticCamera, open_cameras
from server.recording.render import OBSTACLE_COLOUR
from server.ui.scene import default_placements, load_urdf, role_rgb

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def rig_with_camera(rig_name: str, **camera):
    rig = load_rig(CONFIGS / f"{rig_name}.toml")
    cam = CameraConfig(kind="synthetic", **camera)
    return msgspec.structs.replace(rig, cameras={"scene": cam})


def project(cam: CameraConfig, p_world: np.ndarray) -> tuple[float, float]:
    """The pinhole model written out: eye, target, z up, vertical fov; pixel (column, row)."""
    eye, target = np.asarray(cam.eye_m), np.asarray(cam.target_m)
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    d = np.asarray(p_world) - eye
    f = (cam.height_px / 2) / math.tan(math.radians(cam.fov_deg) / 2)
    return ((cam.width_px - 1) / 2 + f * (d @ right) / (d @ fwd), (cam.height_px - 1) / 2 - f * (d @ up) / (d @ fwd))


def frame_points(rig, arm: str, q_bus: np.ndarray, placement) -> dict[str, np.ndarray]:
    """World position of every URDF frame of ``arm`` at ``q_bus`` (pinocchio; base placed like the UI)."""
    cfg = rig.arm(arm)
    model = pin.buildModelFromUrdf(rig.resolve(cfg.urdf))
    data = model.createData()
    q = pin.neutral(model)
    for k, name in enumerate(cfg.joint_names):
        q[model.joints[model.getJointId(name)].idx_q] = q_bus[k]
    pin.framesForwardKinematics(model, data, q)
    yaw = math.radians(placement.yaw_deg)
    rot = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
    return {
        f.name: rot @ data.oMf[i].translation + np.asarray(placement.xyz_m)
        for i, f in enumerate(model.frames)
        if f.name != "universe"
    }


def shade_of(pixel: np.ndarray, rgb01) -> tuple[float, float]:
    """(s, residual): the pixel as s * colour, and how far it is from that line (0..255 units)."""
    c = np.asarray(rgb01) * 255.0
    p = pixel.astype(float)
    s = float(p @ c / (c @ c))
    return s, float(np.linalg.norm(p - s * c))


def assert_arm_colour(img: np.ndarray, uv, rgb01) -> None:
    u, v = round(uv[0]), round(uv[1])
    s, resid = shade_of(img[v, u], rgb01)
    assert 0.4 < s < 1.02 and resid < 8, f"pixel {img[v, u]} at ({u}, {v}) is not a shade of {rgb01}"


def bbox_px(cam, points: list[np.ndarray], margin_m: float):
    """Pixel bounding box of the points, each grown by a cube of +-margin_m."""
    corners = [
        p + np.array([sx, sy, sz]) * margin_m for p in points for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)
    ]
    uv = np.array([project(cam, c) for c in corners])
    return uv.min(axis=0), uv.max(axis=0)


# ------------------------------------------------------------------------------------------------
# Synthetic camera

KOCH_CAM = {
    "width_px": 320,
    "height_px": 240,
    "eye_m": [0.15, 0.85, 0.35],
    "target_m": [0.05, 0.26, 0.13],
    "fov_deg": 50.0,
}
POSES = {
    "koch": ("follower", [0.0, 0.0, 1.57, 0.0, 0.0, 0.0], [0.7, -0.6, 0.9, 0.4, 0.5, -1.0]),
    "aloha": ("left_follower", [0.0, -0.16, -1.40, 0.0, 0.0, 0.0, 0.0], [0.5, 0.4, -0.6, 0.0, 0.6, 0.0, 1.0]),
}
ALOHA_CAM = {
    "width_px": 320,
    "height_px": 240,
    "eye_m": [0.2, 1.645, 0.6],
    "target_m": [0.15, 0.5, 0.3],
    "fov_deg": 55.0,
}


@pytest.mark.parametrize("rig_name, camera", [("koch", KOCH_CAM), ("aloha", ALOHA_CAM)])
def test_two_poses_differ_only_where_the_arm_is(rig_name, camera):
    rig = rig_with_camera(rig_name, **camera)
    cam_cfg = rig.cameras["scene"]
    arm, q_a, q_b = POSES[rig_name]
    cam = SyntheticCamera("scene", cam_cfg, rig)
    img_a = cam.render_now()
    cam.update_state(arm, np.array(q_b))
    img_b = cam.render_now()
    assert img_a.shape == img_b.shape == (cam_cfg.height_px, cam_cfg.width_px, 3)
    assert img_a.dtype == np.uint8
    # Placed where the UI places the arms.
    urdfs = {a: load_urdf(rig.resolve(c.urdf)) for a, c in rig.arms.items() if c.urdf}
    place = default_placements(rig, urdfs)
    assert cam.renderer.placements == place
    pts_a = frame_points(rig, arm, np.array(q_a), place[arm])
    pts_b = frame_points(rig, arm, np.array(q_b), place[arm])
    lo, hi = bbox_px(cam_cfg, list(pts_a.values()) + list(pts_b.values()), margin_m=0.06)
    diff = np.any(img_a != img_b, axis=2)
    rows, cols = np.nonzero(diff)
    assert len(rows) > 100, "moving the arm changed (almost) nothing"
    assert cols.min() >= lo[0] - 1 and cols.max() <= hi[0] + 1, (cols.min(), cols.max(), lo, hi)
    assert rows.min() >= lo[1] - 1 and rows.max() <= hi[1] + 1, (rows.min(), rows.max(), lo, hi)
    outside = np.ones_like(diff)
    outside[max(int(lo[1]), 0) : int(hi[1]) + 2, max(int(lo[0]), 0) : int(hi[0]) + 2] = False
    assert outside.sum() > 0.3 * diff.size and np.array_equal(img_a[outside], img_b[outside])


def test_koch_link_pixels_have_the_arms_colour():
    rig = rig_with_camera("koch", **KOCH_CAM)
    cam_cfg = rig.cameras["scene"]
    cam = SyntheticCamera("scene", cam_cfg, rig)
    cam.render_now()
    place = cam.renderer.placements
    arm, q_a, q_b = POSES["koch"]
    for q in (q_a, q_b):
        cam.update_state(arm, np.array(q))
        img = cam.render_now()
        pts = frame_points(rig, arm, np.array(q), place[arm])
        # Middle of the upper arm (between the shoulder_lift and elbow_flex frames) and of the forearm.
        for a, b in (("upper_arm_link", "forearm_link"), ("forearm_link", "wrist_link")):
            uv = project(cam_cfg, (pts[a] + pts[b]) / 2)
            assert_arm_colour(img, uv, role_rgb(rig.arm(arm)))
    # The leader (blue) stands at its start pose: its upper arm is blue.
    lead = frame_points(rig, "leader", np.array(rig.arm("leader").sim.urdf_arm.q0_rad), place["leader"])
    view = CameraConfig(
        kind="synthetic", width_px=320, height_px=240, eye_m=[0.6, -0.5, 0.3], target_m=[0.0, -0.26, 0.1], fov_deg=50.0
    )
    img = SyntheticCamera("lead", view, msgspec.structs.replace(rig, cameras={"lead": view})).render_now()
    assert_arm_colour(
        img, project(view, (lead["upper_arm_link"] + lead["forearm_link"]) / 2), role_rgb(rig.arm("leader"))
    )
    assert role_rgb(rig.arm("leader")) != role_rgb(rig.arm("follower"))


def is_obstacle_red(pixel: np.ndarray) -> bool:
    r, g, b = (int(c) for c in pixel)
    return r > g + 60 and r > b + 60 and r >= 0.5 * OBSTACLE_COLOUR[0]


@pytest.mark.parametrize(
    "rig_name, camera, arm, centre",
    [
        ("koch", KOCH_CAM, "follower", [0.19, 0.0, 0.05]),
        ("aloha", ALOHA_CAM, "left_follower", [0.6, 0.0, 0.1]),
    ],
)
def test_obstacles_are_drawn(rig_name, camera, arm, centre):
    rig = rig_with_camera(rig_name, **camera)
    cam_cfg = rig.cameras["scene"]
    cam = SyntheticCamera("scene", cam_cfg, rig)
    img = cam.render_now()
    p = np.asarray(cam.renderer.placements[arm].xyz_m) + np.asarray(centre)
    u, v = (round(c) for c in project(cam_cfg, p))
    assert is_obstacle_red(img[v, u]), img[v, u]
    # Without the obstacle (a rig whose follower has none) that pixel is not red.
    sim = rig.arm(arm).sim
    bare_arm = msgspec.structs.replace(
        rig.arm(arm), sim=msgspec.structs.replace(sim, urdf_arm=msgspec.structs.replace(sim.urdf_arm, obstacles=[]))
    )
    bare = msgspec.structs.replace(rig, arms={**rig.arms, arm: bare_arm})
    img2 = SyntheticCamera("scene", cam_cfg, bare).render_now()
    assert not is_obstacle_red(img2[v, u]), img2[v, u]


def test_single_link_walls_and_sizes():
    """xm430_pair: the follower's single-link obstacle angle is drawn as a wall; both sizes render."""
    for w, h in ((320, 240), (640, 480)):
        rig = rig_with_camera(
            "xm430_pair", width_px=w, height_px=h, eye_m=[0.25, -0.1, 0.35], target_m=[0.0, 0.0, 0.02], fov_deg=60.0
        )
        cam = SyntheticCamera("scene", rig.cameras["scene"], rig)
        img = cam.render_now()
        assert img.shape == (h, w, 3) and img.dtype == np.uint8
        assert len(cam.renderer.obstacles) >= 1
        assert np.count_nonzero([is_obstacle_red(p) for p in img.reshape(-1, 3)[::7]]) > 5


def test_synthetic_thread_start_latest_stop():
    rig = rig_with_camera("koch", width_px=160, height_px=120, fps=60.0)
    cam = open_cameras(rig)["scene"]
    assert isinstance(cam, SyntheticCamera)
    assert (cam.name, cam.width_px, cam.height_px, cam.fps) == ("scene", 160, 120, 60.0)
    assert cam.latest() is None and not cam.stale and cam.error is None
    try:
        cam.start()
        first = cam.wait_frame(timeout_s=10.0)
        assert isinstance(first, CameraFrame) and first.image.shape == (120, 160, 3)
        assert abs(first.stamp_ns - time.time_ns()) < 10e9
        stamps = [first.stamp_ns]
        for _ in range(4):
            stamps.append(cam.wait_frame(timeout_s=10.0, after_ns=stamps[-1]).stamp_ns)
        assert all(b > a for a, b in itertools.pairwise(stamps))
        with pytest.raises(ValueError):
            first.image[0, 0, 0] = 1  # frames are shared: read-only
        renders = cam.renders
        cam.update_state("follower", np.array([0.8, -0.5, 1.0, 0.2, 0.0, -1.0]))
        moved = cam.wait_frame(timeout_s=10.0, after_ns=stamps[-1])
        for _ in range(200):  # the frame rendered after the update (a few frames at most)
            if cam.renders > renders and moved.image is not first.image:
                break
            moved = cam.wait_frame(timeout_s=10.0, after_ns=moved.stamp_ns)
        assert not np.array_equal(moved.image, first.image)
        with pytest.raises(CameraError, match="follower"):
            cam.update_state("follower", np.zeros(3))
        cam.update_state("nobody", np.zeros(3))  # not drawn by this camera: ignored
        assert not cam.stale and cam.error is None
    finally:
        cam.stop()
        cam.stop()
    assert not cam.running
    assert cam.latest() is not None  # the last frame stays


def test_synthetic_camera_on_an_arm_without_urdf_names_the_arm():
    rig = load_rig(CONFIGS / "koch.toml")
    no_urdf = msgspec.structs.replace(rig.arm("leader"), urdf=None)
    rig = msgspec.structs.replace(
        rig, arms={**rig.arms, "leader": no_urdf}, cameras={"top": CameraConfig(kind="synthetic", arms=["leader"])}
    )
    with pytest.raises(CameraError, match="'leader'") as err:
        open_cameras(rig)
    assert "urdf" in str(err.value) and "'top'" in str(err.value)
    assert isinstance(err.value, IgbtError)
    # Without an explicit list the camera draws the arms that have one.
    rig = msgspec.structs.replace(rig, cameras={"top": CameraConfig(kind="synthetic")})
    assert open_cameras(rig)["top"].arms == ["follower"]


def test_config_refuses_a_camera_of_an_unknown_arm(tmp_path):
    (tmp_path / "urdf").symlink_to(CONFIGS / "urdf")
    text = (CONFIGS / "koch.toml").read_text()
    path = tmp_path / "koch_cam.toml"
    path.write_text(text + '\n[cameras.side]\nkind = "synthetic"\narms = ["follower", "nope"]\n')
    with pytest.raises(ConfigError, match="nope"):
        load_rig(path)
    path.write_text(
        text + '\n[cameras.side]\nkind = "synthetic"\narms = ["follower"]\n[cameras.wrist]\ndevice = "/dev/video0"\n'
    )
    cams = open_cameras(load_rig(path))
    assert isinstance(cams["side"], SyntheticCamera) and isinstance(cams["wrist"], OpenCVCamera)


# ------------------------------------------------------------------------------------------------
# OpenCV camera on a real video source (a file written here)


def write_video(path: Path, n_frames: int, size=(64, 48), fps=20.0) -> None:
    """Left half pure red, right half pure blue (written as BGR), a grey bar that grows per frame."""
    w, h = size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"FFV1"), fps, (w, h))
    assert writer.isOpened()
    for i in range(n_frames):
        bgr = np.zeros((h, w, 3), np.uint8)
        bgr[:, : w // 2] = (0, 0, 255)
        bgr[:, w // 2 :] = (255, 0, 0)
        bgr[h - 4 :, : i + 1] = (128, 128, 128)
        writer.write(bgr)
    writer.release()


def test_opencv_capture_converts_resizes_and_goes_stale(tmp_path):
    video = tmp_path / "clip.avi"
    write_video(video, n_frames=12)
    cfg = CameraConfig(kind="opencv", device=str(video), width_px=32, height_px=24, fps=40.0)
    cam = OpenCVCamera("wrist", cfg, stale_after_s=0.3)
    assert cam.latest() is None
    try:
        cam.start()
        first = cam.wait_frame(timeout_s=10.0)
        assert first is not None and first.image.shape == (24, 32, 3) and first.image.dtype == np.uint8
        assert cam.source_size == (64, 48)
        assert tuple(first.image[8, 4]) == (255, 0, 0)  # red stays red (BGR -> RGB)
        assert tuple(first.image[8, 28]) == (0, 0, 255)  # blue stays blue
        stamps = [first.stamp_ns]
        while len(stamps) < 5:
            f = cam.wait_frame(timeout_s=10.0, after_ns=stamps[-1])
            assert f is not None and f.stamp_ns > stamps[-1]
            stamps.append(f.stamp_ns)
        deadline = time.monotonic() + 20.0
        while not cam.stale and time.monotonic() < deadline:
            time.sleep(0.05)
        assert cam.stale, "a camera whose source ended must turn stale"
        assert cam.frames == 12
        last = cam.latest()
        assert last is not None and last.stamp_ns >= stamps[-1]
        assert "wrist" in cam.error and "no frame for" in cam.error and "read() failed" in cam.error
        # The last frame has the longest grey bar (frame 12 of 12, 12 px of 64, 6 of 32 after resizing).
        assert last.image[-1, 4, 0] > 60 and last.image[-1, 20, 0] < 40
    finally:
        cam.stop()
        cam.stop()
    assert not cam.running


@pytest.mark.parametrize("device, node", [("/dev/video99", "/dev/video99"), ("99", "/dev/video99")])
def test_opencv_missing_device_names_camera_and_device(device, node):
    cam = OpenCVCamera("wrist", CameraConfig(kind="opencv", device=device))
    with pytest.raises(CameraError) as err:
        cam.start()
    msg = str(err.value)
    assert "'wrist'" in msg and node in msg and "v4l2-ctl --list-devices" in msg
    assert not cam.running and cam.latest() is None
    cam.stop()


def test_opencv_missing_file_and_unplayable_file(tmp_path):
    with pytest.raises(CameraError, match="no such file"):
        OpenCVCamera("side", CameraConfig(device=str(tmp_path / "none.avi"))).start()
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video" * 10)
    with pytest.raises(CameraError, match=r"'side'.*could not open"):
        OpenCVCamera("side", CameraConfig(device=str(junk))).start()


def follower_with_urdf(rig, text: str, path: Path):
    path.write_text(text)
    arm = msgspec.structs.replace(rig.arm("follower"), urdf=str(path))
    return msgspec.structs.replace(rig, arms={**rig.arms, "follower": arm})


def test_links_without_visuals_are_sticks_and_meshes_their_boxes(tmp_path):
    import re

    import trimesh

    rig = rig_with_camera("koch", **KOCH_CAM)
    cam_cfg = rig.cameras["scene"]
    urdf_text = Path(rig.resolve(rig.arm("follower").urdf)).read_text()
    arm, _, q = POSES["koch"]
    reference = SyntheticCamera("scene", cam_cfg, rig)
    reference.update_state(arm, np.array(q))
    ref_img = reference.render_now()
    pts = frame_points(rig, arm, np.array(q), reference.renderer.placements[arm])
    mid = project(cam_cfg, (pts["upper_arm_link"] + pts["forearm_link"]) / 2)
    # No <visual> at all: every link is drawn as sticks between its joints.
    bare = follower_with_urdf(rig, re.sub(r"<visual>.*?</visual>", "", urdf_text, flags=re.S), tmp_path / "bare.urdf")
    sticks = SyntheticCamera("scene", cam_cfg, bare)
    sticks.update_state(arm, np.array(q))
    img = sticks.render_now()
    assert_arm_colour(img, mid, role_rgb(rig.arm(arm)))
    assert not np.array_equal(img, ref_img)
    # The upper arm's box as a mesh file: drawn as its oriented bounding box, i.e. the same box.
    trimesh.creation.box(extents=(0.02, 0.03, 0.1)).export(tmp_path / "upper.stl")
    meshed_text = urdf_text.replace('<box size="0.02 0.03 0.1"/>', '<mesh filename="upper.stl"/>')
    assert meshed_text != urdf_text
    meshed = SyntheticCamera("scene", cam_cfg, follower_with_urdf(rig, meshed_text, tmp_path / "meshed.urdf"))
    meshed.update_state(arm, np.array(q))
    img = meshed.render_now()
    assert_arm_colour(img, mid, role_rgb(rig.arm(arm)))
    assert np.count_nonzero(np.any(img != ref_img, axis=2)) < 0.002 * img.shape[0] * img.shape[1]


def test_opencv_camera_restarts_after_stop(tmp_path):
    video = tmp_path / "clip.avi"
    write_video(video, n_frames=4)
    cam = OpenCVCamera("wrist", CameraConfig(device=str(video), width_px=64, height_px=48, fps=50.0))
    last_ns = -1
    for _ in range(2):
        cam.start()
        frame = cam.wait_frame(timeout_s=10.0, after_ns=last_ns)
        assert frame is not None and frame.stamp_ns > last_ns and frame.image.shape == (48, 64, 3)
        last_ns = frame.stamp_ns
        cam.stop()
        assert not cam.running and not cam.stale
    assert cam.frames >= 2


@pytest.mark.slow
def test_a_lost_live_source_is_reopened_when_it_comes_back():
    """A stream (as a camera unplugged and plugged back in): stale while gone, frames again after."""
    from mjpeg_server import MjpegStream

    stream = MjpegStream().start()
    cfg = CameraConfig(kind="opencv", device=stream.url, width_px=64, height_px=48, fps=20.0)
    cam = OpenCVCamera("wrist", cfg, stale_after_s=0.3)
    try:
        cam.start()
        first = cam.wait_frame(timeout_s=10.0)
        assert first is not None
        stream.stop()  # unplugged
        deadline = time.monotonic() + 10.0
        while not cam.stale and time.monotonic() < deadline:
            time.sleep(0.05)
        assert cam.stale and "wrist" in cam.error
        gone = cam.latest()
        time.sleep(2.5)  # it keeps trying while the source is gone
        assert cam.reopens == 0 and cam.stale and "reopening it every" in cam.error
        stream.start()  # plugged back in, same URL
        again = cam.wait_frame(timeout_s=15.0, after_ns=gone.stamp_ns)
        assert again is not None and again.stamp_ns > gone.stamp_ns, "no frame after the source came back"
        assert cam.reopens == 1 and not cam.stale and cam.error is None
    finally:
        cam.stop()
        stream.stop()
    assert not cam.running
