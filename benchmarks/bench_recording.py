"""Cost of recording a LeRobot dataset: add_frame and end_episode times, throughput, bytes per frame.

Writes episodes as the recorder will (50 Hz; follower/leader state, effort, action, gates as
float32 vectors; one camera) as fast as the writer takes them, to a temporary directory.
Prints median and p99 of add_frame (the cost inside the recording loop: validation, the staged
record, a copy to the encoder thread) and of end_episode (encoder flush, Parquet, metadata,
fsyncs), frames/s over whole episodes, and bytes per frame on disk. Unpaced runs push frames as
fast as the writer takes them (add_frame's p99 then includes waiting for the encoder's queue);
the paced run feeds them at 50 Hz, as a recording does.

Usage:
    .venv/bin/python benchmarks/bench_recording.py [--episodes 5] [--seconds 10] [--width 320 --height 240]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from server.recording.dataset import DatasetWriter, Feature, open_dataset

JOINTS = [f"joint_{i}" for i in range(6)]


def features(width: int, height: int, video: bool) -> dict[str, Feature]:
    out = {
        k: Feature("float32", (6,), JOINTS)
        for k in (
            "observation.state",
            "observation.velocity",
            "observation.effort",
            "observation.leader_state",
            "observation.leader_effort",
            "observation.gate",
            "observation.gravity_ff",
            "action",
        )
    }
    if video:
        out["observation.images.scene"] = Feature("video", (height, width, 3), ["height", "width", "channels"])
    return out


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs) * 1e3, q))


def run(episodes: int, seconds: float, width: int, height: int, video: bool, paced: bool = False) -> None:
    fps = 50
    n = int(seconds * fps)
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:height, 0:width]
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "bench"
        feats = features(width, height, video)
        add_s: list[float] = []
        end_s: list[float] = []
        t_all = time.perf_counter()
        with DatasetWriter.create(root, repo_id="local/bench", fps=fps, features=feats) as w:
            for e in range(episodes):
                w.begin_episode(task="bench", metadata={"mode": "igbt"})
                t_ep = time.perf_counter()
                for i in range(n):
                    if paced:  # frames arrive at the recorder's rate, as in a real session
                        time.sleep(max(0.0, t_ep + i / fps - time.perf_counter()))
                    frame: dict[str, np.ndarray] = {
                        k: rng.standard_normal(6).astype(np.float32) for k, f in feats.items() if not f.is_video
                    }
                    if video:
                        img = np.empty((height, width, 3), np.uint8)
                        img[..., 0] = (x + 3 * i) % 256
                        img[..., 1] = (y + e * 20) % 256
                        img[..., 2] = 128
                        frame["observation.images.scene"] = img
                    t0 = time.perf_counter()
                    w.add_frame(frame, timestamp_s=i / fps)
                    add_s.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                w.end_episode(success=True)
                end_s.append(time.perf_counter() - t0)
            codec = w.codec or "-"
        total_s = time.perf_counter() - t_all
        ds = open_dataset(root)
        data_bytes = sum(p.stat().st_size for p in (root / "data").rglob("*.parquet"))
        video_bytes = sum(p.stat().st_size for p in (root / "videos").rglob("*.mp4")) if video else 0
        frames = ds.num_frames
    label = (f"{width}x{height} {codec}" if video else "numeric only") + (", paced at 50 Hz" if paced else "")
    print(f"recording, {label}: {episodes} episodes x {n} frames, {len(feats)} features")
    print(f"  add_frame   median {pct(add_s, 50):.3f} ms  p99 {pct(add_s, 99):.3f} ms")
    print(f"  end_episode median {pct(end_s, 50):.1f} ms  p99 {pct(end_s, 99):.1f} ms")
    if not paced:
        print(f"  throughput  {frames / total_s:.0f} frames/s (wall, incl. end_episode; the recorder needs {fps})")
    print(
        f"  on disk     {data_bytes / frames:.0f} B/frame numeric (Parquet)"
        + (f", {video_bytes / frames:.0f} B/frame video" if video else "")
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    a = ap.parse_args()
    run(a.episodes, a.seconds, a.width, a.height, video=False)
    run(a.episodes, a.seconds, a.width, a.height, video=True)
    run(2, 5.0, a.width, a.height, video=True, paced=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
