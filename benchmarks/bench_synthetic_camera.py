"""Synthetic camera: render time per frame and the render thread's CPU share.

1. Render time: ``SceneRenderer.render`` on the caller's thread, a new random pose of
   every arm each frame (so every frame is really rendered), for the koch and aloha
   rigs at 320x240 and 640x480, with the suggested views of the rigs. Prints median
   and p99 in ms.
2. CPU share: a started ``SyntheticCamera`` at 30 fps, 320x240, on the koch rig, fed a
   new pose of both arms every 10 ms (as the recorder does at 100 Hz): CPU time of the
   render thread (its own pthread CPU clock) over wall time. Goal: < 15 % of one core.

Usage:
    .venv/bin/python benchmarks/bench_synthetic_camera.py [--frames 300] [--seconds 5]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import msgspec
import numpy as np

from agents.config import CameraConfig, load_rig
from server.recording.cameras import SyntheticCamera

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
VIEWS = {  # eye_m, target_m, fov_deg: the views suggested for the shipped rigs
    "koch": ([0.7, -0.45, 0.45], [0.08, 0.0, 0.12], 50.0),
    "aloha": ([3.8, 0.0, 1.5], [0.35, 0.0, 0.3], 60.0),
}


def camera(rig_name: str, width: int, height: int, fps: float = 30.0) -> tuple[SyntheticCamera, object]:
    rig = load_rig(CONFIGS / f"{rig_name}.toml")
    eye, target, fov = VIEWS[rig_name]
    cfg = CameraConfig(
        kind="synthetic", width_px=width, height_px=height, fps=fps, eye_m=eye, target_m=target, fov_deg=fov
    )
    rig = msgspec.structs.replace(rig, cameras={"scene": cfg})
    return SyntheticCamera("scene", cfg, rig), rig


def random_pose(rig, arm: str, rng: np.random.Generator) -> np.ndarray:
    joints = rig.arm(arm).bus.joints
    lo = np.array([j.min_rad if j.min_rad is not None else -1.5 for j in joints])
    hi = np.array([j.max_rad if j.max_rad is not None else 1.5 for j in joints])
    return rng.uniform(np.maximum(lo, -1.5), np.minimum(hi, 1.5))


def render_times(rig_name: str, width: int, height: int, frames: int) -> np.ndarray:
    cam, rig = camera(rig_name, width, height)
    cam.render_now()  # sets up the renderer
    renderer = cam.renderer
    assert renderer is not None
    rng = np.random.default_rng(0)
    poses = [{a: random_pose(rig, a, rng) for a in cam.arms} for _ in range(frames)]
    out = np.empty(frames)
    for i, q in enumerate(poses):
        t0 = time.perf_counter()
        renderer.render(q)
        out[i] = time.perf_counter() - t0
    return out * 1e3


def cpu_share(seconds: float) -> tuple[float, int, float]:
    """(CPU share of the render thread, frames published, frames per second) over ``seconds``."""
    cam, rig = camera("koch", 320, 240, fps=30.0)
    rng = np.random.default_rng(1)
    cam.start()
    try:
        cam.wait_frame(timeout_s=10.0)
        thread = cam._thread
        assert thread is not None and thread.ident is not None  # started
        clock = time.pthread_getcpuclockid(thread.ident)
        cpu0, wall0, frames0 = time.clock_gettime(clock), time.monotonic(), cam.frames
        while time.monotonic() - wall0 < seconds:
            for a in cam.arms:
                cam.update_state(a, random_pose(rig, a, rng))
            time.sleep(0.01)
        cpu1, wall1, frames1 = time.clock_gettime(clock), time.monotonic(), cam.frames
    finally:
        cam.stop()
    return (cpu1 - cpu0) / (wall1 - wall0), frames1 - frames0, (frames1 - frames0) / (wall1 - wall0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    print("render time per frame (new random pose each frame)")
    for rig_name in VIEWS:
        for w, h in ((320, 240), (640, 480)):
            ms = render_times(rig_name, w, h, args.frames)
            print(
                f"  {rig_name:6s} {w}x{h}: median {np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms"
                f" ({args.frames} frames)"
            )
    share, frames, rate = cpu_share(args.seconds)
    print(
        f"render thread, koch 320x240 at 30 fps, poses at 100 Hz: {100 * share:.1f} % of one core "
        f"({frames} frames, {rate:.1f} fps; goal < 15 %)"
    )


if __name__ == "__main__":
    main()
