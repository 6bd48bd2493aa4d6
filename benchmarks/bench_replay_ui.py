"""Cost of the replay page (`igbt replay`) on a 60 s episode at 50 fps with one 320x240 camera.

Writes the episode (xm430_pair layout) to a temporary directory, then prints:
- loading: the episode model, decoding the camera into JPEG frames (time, kept bytes);
- while playing at 1x with a headless chromium client on the page (unless --no-browser): the
  server-side cost of a render (poses + camera frame + slider) and of a trace push, median and
  p99, and renders per second against the 30 Hz render loop;
- a scrub: 50 seeks to random times, each followed by a forced render;
- the browser's frame interval (requestAnimationFrame), median and p99.

Usage:
    .venv/bin/python benchmarks/bench_replay_ui.py [--seconds 60] [--play-s 10] [--no-browser]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "support"))

from agents.config import load_rig
from server.recording.dataset import DatasetWriter, open_dataset
from server.recording.features import rig_layout
from server.recording.replay_model import load_episode
from server.recording.replay_ui import ReplayApp, ReplayOptions

CONFIG = ROOT / "configs" / "xm430_pair.toml"
FPS = 50


def write(root: Path, seconds: float, h: int, w: int) -> None:
    rig = load_rig(CONFIG)
    layout = rig_layout(rig, camera_shapes={"scene": (h, w)})
    yy, xx = np.mgrid[0:h, 0:w]
    with DatasetWriter.create(
        root,
        repo_id="local/bench",
        fps=FPS,
        features=layout.features,
        robot_type=rig.name,
        metadata={"rig": rig.name, "config": str(CONFIG)},
    ) as wr:
        wr.begin_episode(task="bench")
        for i in range(int(seconds * FPS)):
            t = i / FPS
            f: dict[str, np.ndarray] = {
                k: np.zeros(v.shape, dtype=np.float32) for k, v in layout.features.items() if not v.is_video
            }
            q = 0.4 * np.sin(2 * np.pi * 0.3 * t)
            f["action"][0], f["observation.state"][0], f["observation.leader.state"][0] = q, q * 0.98, q * 1.02
            f["observation.effort"][0] = 0.3 * np.cos(2 * np.pi * 0.3 * t)
            f["observation.gate"][0] = 0.2 + 0.1 * np.sin(t)
            img = np.zeros((h, w, 3), dtype=np.uint8)
            img[..., 0] = (xx * 255 // w).astype(np.uint8)
            img[..., 2] = (yy * 255 // h).astype(np.uint8)
            c = (3 * i) % (w - 40)
            img[h // 3 : h // 3 + 60, c : c + 40] = 250
            f["observation.images.scene"] = img
            wr.add_frame(f, timestamp_s=t)
        wr.end_episode()


def stats(name: str, xs: list[float], unit: float = 1e3, label: str = "ms") -> None:
    if not xs:
        print(f"{name}: no samples")
        return
    a = np.asarray(xs) * unit
    print(f"{name}: median {np.median(a):.2f} {label}, p99 {np.percentile(a, 99):.2f} {label}, n={len(a)}")


RAF_JS = """(ms) => new Promise(done => { const ts = []; const t0 = performance.now();
  function f(t) { ts.push(t); if (t - t0 < ms) requestAnimationFrame(f); else done(ts); }
  requestAnimationFrame(f); })"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--play-s", type=float, default=10.0)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--height", type=int, default=240)
    ap.add_argument("--no-browser", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="igbt-bench-replay-") as tmp:
        root = Path(tmp) / "ds"
        t0 = time.perf_counter()
        write(root, args.seconds, args.height, args.width)
        print(
            f"wrote {args.seconds:.0f} s at {FPS} fps with a {args.width}x{args.height} camera in "
            f"{time.perf_counter() - t0:.1f} s"
        )
        t0 = time.perf_counter()
        model, cams = load_episode(open_dataset(root), 0)
        print(f"episode model: {model.n} frames in {time.perf_counter() - t0:.2f} s")
        t0 = time.perf_counter()
        for c in cams:
            c.load()
        kept = sum(c.memory_bytes for c in cams)
        print(
            f"camera decode: {sum(len(c) for c in cams)} frames in {time.perf_counter() - t0:.2f} s, "
            f"kept {kept / 1e6:.1f} MB as JPEG ({kept / max(sum(len(c) for c in cams), 1) / 1e3:.1f} kB a frame)"
        )
        from rig_runner import free_tcp_port

        app = ReplayApp(model, cams, ReplayOptions(port=free_tcp_port()))
        pw = browser = page = None
        try:
            use_browser = not args.no_browser
            if use_browser:
                from chromium import CHROMIUM, launch

                if not os.path.exists(CHROMIUM):
                    print(f"{CHROMIUM} absent: no browser client")
                    use_browser = False
            if use_browser:
                from playwright.sync_api import sync_playwright

                pw = sync_playwright().start()
                browser = launch(pw)
                page = browser.new_page(viewport={"width": 1280, "height": 760})
                page.set_default_timeout(60_000)
                page.goto(app.url)
                page.locator("canvas").first.wait_for()
                page.locator("img").first.wait_for()
                time.sleep(2.0)
            for v in app.timings_s.values():
                v.clear()
            renders0 = app.renders
            app.seek(0.0)
            app.toggle()
            t0 = time.monotonic()
            raf = page.evaluate(RAF_JS, int(min(args.play_s, 5.0) * 1000)) if page is not None else None
            time.sleep(max(args.play_s - (time.monotonic() - t0), 0.0))
            app.toggle()
            elapsed = time.monotonic() - t0
            print(
                f"playing {elapsed:.1f} s at 1x: {(app.renders - renders0) / elapsed:.1f} renders/s "
                f"(loop {app.options.render_rate_hz:.0f} Hz), time reached {app.timeline.t_s:.2f} s"
            )
            stats("render (poses + camera + slider)", app.timings_s["render"])
            stats("trace push", app.timings_s["traces"])
            if raf:
                stats("browser frame interval (rAF)", list(np.diff(raf)), unit=1.0)
            rng = np.random.default_rng(0)
            seeks = []
            for t in rng.uniform(0, model.duration_s, 50):
                s0 = time.perf_counter()
                app.seek(float(t))
                app._render(force=True)
                seeks.append(time.perf_counter() - s0)
            stats("scrub (seek + forced render incl. traces)", seeks)
        finally:
            if browser is not None:
                browser.close()
            if pw is not None:
                pw.stop()
            app.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
