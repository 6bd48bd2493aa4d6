"""Take web_assets/screenshot.png (the README's picture) from the real page.

Starts `igbt demo` on the emulated xm430_pair with the leader pushed into the
follower's obstacle (so the gate is open in the traces), opens the UI in
headless chromium and saves the page. Needs /usr/bin/chromium and playwright.

    .venv/bin/python scripts/ui_screenshot.py [--out web_assets/screenshot.png] [--rig-config FILE]
"""

from __future__ import annotations

import argparse
import socket
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "support"))

from chromium import launch
from ui_rig import lenient_config, start_demo


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(ROOT / "web_assets" / "screenshot.png"))
    ap.add_argument("--rig-config", default=str(ROOT / "configs" / "xm430_pair.toml"))
    ap.add_argument("--push", type=float, default=0.1, help="torque on the emulated leader's first joint (N m)")
    ap.add_argument("--wait", type=float, default=8.0, help="seconds of live traces before the picture")
    ap.add_argument("--rate-hz", type=float, help="agents' loop rate instead of the config's (a busy machine)")
    ap.add_argument("--browser-nice", type=int, default=0, help="chromium's niceness (tests use +10)")
    args = ap.parse_args()
    from playwright.sync_api import sync_playwright

    port = free_port()
    tmp = tempfile.TemporaryDirectory(prefix="igbt-shot-")
    config = lenient_config(Path(args.rig_config).resolve(), Path(tmp.name), rate_hz=args.rate_hz)
    demo = start_demo(config, f"tcp/127.0.0.1:{free_port()}", "--ui-port", str(port), "--push", str(args.push))
    try:
        with sync_playwright() as p:
            browser = launch(p, nice=args.browser_nice)
            page = browser.new_page(viewport={"width": 1440, "height": 860}, device_scale_factor=1)
            try:
                page.goto(f"http://127.0.0.1:{port}")
            except Exception:
                print("\n".join(demo.lines[-25:]))
                raise
            page.get_by_role("button", name="STOP", exact=True).wait_for(timeout=30_000)
            time.sleep(args.wait)
            for close in page.locator(".mantine-Notification-closeButton").all():
                close.click()  # the "software WebGL" notice of headless chromium
            time.sleep(0.5)
            page.screenshot(path=args.out)
            browser.close()
        if demo.proc.poll() is not None:
            print("igbt demo exited before the picture:\n" + "\n".join(demo.lines[-40:]))
            return 1
        print(f"saved {args.out}")
        return 0
    finally:
        demo.stop(timeout_s=20)
        tmp.cleanup()


if __name__ == "__main__":
    sys.exit(main())
