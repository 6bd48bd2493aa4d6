"""Synthetic episodes for the recording tests: numeric features and camera frames, deterministic.

Also runnable as a script that records until killed (the SIGKILL tests):
    python tests/support/recording_synth.py ROOT --finished 2 [--video]
writes 2 finished episodes, then starts a third, prints "STAGING" after 30 frames and keeps
adding frames (sleeping) until it is killed (it gives up after 3000 frames).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from server.recording.dataset import DatasetWriter, Feature

JOINTS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
FPS = 50
H, W = 48, 64
CAM = "observation.images.scene"


def features(video: bool = True, height: int = H, width: int = W) -> dict[str, Feature]:
    out = {
        "observation.state": Feature(dtype="float32", shape=(6,), names=list(JOINTS)),
        "observation.effort": Feature(dtype="float32", shape=(6,), names=list(JOINTS)),
        "action": Feature(dtype="float32", shape=(6,), names=list(JOINTS)),
        "observation.gate": Feature(dtype="float32", shape=(1,), names=["gate"]),
    }
    if video:
        out[CAM] = Feature(dtype="video", shape=(height, width, 3), names=["height", "width", "channels"])
    return out


def numeric(episode: int, i: int) -> dict[str, np.ndarray]:
    t = i / FPS
    q = np.array([np.sin(t + j + episode) for j in range(6)], dtype=np.float32)
    return {
        "observation.state": q,
        "observation.effort": 0.1 * q + episode,
        "action": q + 0.01,
        "observation.gate": np.array([float(i % 2)], dtype=np.float32),
    }


def image(episode: int, i: int, height: int = H, width: int = W) -> np.ndarray:
    """A smooth gradient whose level moves with the frame, and a bright square that walks."""
    y, x = np.mgrid[0:height, 0:width]
    img = np.zeros((height, width, 3), dtype=np.uint8)
    img[..., 0] = (x * 255 // max(width - 1, 1)).astype(np.uint8)
    img[..., 1] = np.uint8((40 + 2 * i + 30 * episode) % 256)
    img[..., 2] = (y * 255 // max(height - 1, 1)).astype(np.uint8)
    c = (i * 2) % (width - 12)
    img[8:20, c : c + 12] = 250
    return img


def frame(episode: int, i: int, video: bool = True) -> dict[str, np.ndarray]:
    out = numeric(episode, i)
    if video:
        out[CAM] = image(episode, i)
    return out


def record(
    w: DatasetWriter, episode: int, n: int, video: bool = True, task: str = "push the block", success: bool = True
) -> int:
    w.begin_episode(task=task, metadata={"mode": "igbt", "rate_hz": 250})
    for i in range(n):
        w.add_frame(frame(episode, i, video), timestamp_s=i / FPS)
    return w.end_episode(success=success, notes=f"episode {episode}")


def kill_mid_episode(root: Path, video: bool, after_s: float = 0.0) -> None:
    """Run tests/support/recording_synth.py until it stages a third episode (30 frames, then about 100
    frames/s), wait ``after_s``, then SIGKILL it. The video encoders lag a few frames behind
    (their lookahead and the fragment being written): give them ``after_s`` to have some."""
    cmd = [sys.executable, str(Path(__file__).resolve()), str(root), "--finished", "2"]
    proc = subprocess.Popen(
        cmd + (["--video"] if video else []), stdout=subprocess.PIPE, text=True, cwd=Path(__file__).resolve().parents[2]
    )
    assert proc.stdout is not None  # stdout=PIPE
    try:
        assert proc.stdout.readline().strip() == "STAGING"
        time.sleep(after_s)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def main(argv: list[str]) -> int:
    root = Path(argv[0])
    finished = int(argv[argv.index("--finished") + 1])
    video = "--video" in argv
    w = DatasetWriter.create(root, repo_id="local/test", fps=FPS, features=features(video), robot_type="koch")
    for e in range(finished):
        record(w, e, 100, video)
    w.begin_episode(task="interrupted", metadata={"mode": "igbt"})
    i = 0
    while i < 3000:  # bounded: 60 s of frames if nobody kills it
        w.add_frame(frame(finished, i, video), timestamp_s=i / FPS)
        i += 1
        if i == 30:
            print("STAGING", flush=True)
        if i >= 30:
            time.sleep(0.01)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
