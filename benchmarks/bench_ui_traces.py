"""What the live traces cost: time per trace update in the UI process, bytes per push, and the page's CPU.

Builds the real trace panel (server/ui/traces.py) on a real viser server and a real Telemetry
(Zenoh on loopback, no rig) for ALOHA (14 joints), its buffers filled with 30 s at 50 Hz. Then,
for 1 and 4 joints shown and the 10 s and 30 s windows, it appends one sample and calls
``TracePanel.update()`` ``--pushes`` times (what `igbt ui` does at ``--trace-rate``, 5 Hz), and
reports per push:

- ``update``: the wall time of ``update()`` in the UI process (snapshots under the telemetry
  lock, the window cut, decimation to 600 points, queueing the two charts' data);
- ``encode``: what viser then does once per connected page with those two messages (msgpack +
  zstd of the envelope; the arrays go as raw binary buffers);
- ``bytes``: what one push puts on the websocket.

With ``--browser``, a headless chromium (tests/support/chromium.py, the 3D view not painted)
shows the panel while it is pushed at 5 Hz for ``--seconds`` per case, and the CPU chromium
used is reported (% of one core).

    .venv/bin/python benchmarks/bench_ui_traces.py [--pushes 200] [--browser] [--seconds 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "support")]

import msgspec.msgpack
import viser
import zstandard
from viser import _messages

from agents.config import load_rig
from agents.zenoh_session import ZenohConfig, open_session
from server.ui.telemetry import TRACE_FIELDS, Telemetry
from server.ui.traces import NONE, TracePanel


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _append(tel: Telemetry, t: float, rng: np.random.Generator) -> None:
    with tel.lock:
        for buf in tel.traces.values():
            buf.append(t, rng.normal(size=(len(TRACE_FIELDS), buf.n_joints)))


def _encode_s(panel: TracePanel) -> tuple[float, int]:
    """Seconds and bytes of what viser sends one page for one push (both charts' data)."""
    t0 = time.perf_counter()
    buffers: list[memoryview] = []
    msgs = [
        _messages.GuiUpdateMessage(plot._impl.uuid, {"data": plot.data}).as_serializable_dict(buffers)
        for plot in (panel.currents, panel.positions)
    ]
    inner = msgspec.msgpack.encode({"messages": msgs, "timestampSec": 0.0})
    compressed = zstandard.ZstdCompressor().compress(inner)
    return time.perf_counter() - t0, len(compressed) + sum(b.nbytes for b in buffers)


def _cpu_s(pids: list[int]) -> float:
    import os

    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += sum(int(x) for x in fields[11:15]) / tick
    return total


def _chromium_pids() -> list[int]:
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if b"chromium" in (p / "cmdline").read_bytes()[:200]:
                    out.append(int(p.name))
            except OSError:
                pass
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pushes", type=int, default=200)
    ap.add_argument("--browser", action="store_true", help="also measure a headless chromium showing the charts")
    ap.add_argument("--seconds", type=float, default=10.0, help="per case, with --browser")
    args = ap.parse_args()

    rig = load_rig(ROOT / "configs" / "aloha.toml")
    session = open_session(ZenohConfig(mode="peer", listen=(f"tcp/127.0.0.1:{_free_port()}",)))
    port = _free_port()
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    tel = Telemetry(rig, session)
    rng = np.random.default_rng(0)
    n0 = round(30.0 * tel.trace_rate_hz) + 1
    for k in range(n0):
        _append(tel, k / tel.trace_rate_hz, rng)
    panel = TracePanel(server, rig, tel)
    labels = list(panel.choices)
    cases = [(1, "10 s"), (4, "10 s"), (1, "30 s"), (4, "30 s")]
    t = n0 / tel.trace_rate_hz

    def show(n_joints: int, window: str) -> None:
        panel.window.value = window  # type: ignore[misc]  # viser: the setter is not next to its getter
        for k, picker in enumerate(panel.pickers[1:], start=1):
            picker.value = labels[k * 3] if k < n_joints else NONE  # type: ignore[misc]
        panel.update()

    print(f"ALOHA, {len(labels)} joints, buffers of {n0} samples (30 s at {tel.trace_rate_hz:g} Hz)")
    print("| joints | window | points/series | update median / p99 | encode per page median | bytes per push |")
    print("|---|---|---|---|---|---|")
    for n_joints, window in cases:
        show(n_joints, window)
        upd, enc, size = [], [], 0
        for _ in range(args.pushes):
            t += 1.0 / tel.trace_rate_hz
            _append(tel, t, rng)
            t0 = time.perf_counter()
            assert panel.update()
            upd.append(time.perf_counter() - t0)
            e, size = _encode_s(panel)
            enc.append(e)
        u = np.array(upd) * 1e3
        print(
            f"| {n_joints} | {window} | {panel.currents.data[0].size} | {np.median(u):.2f} / "
            f"{np.percentile(u, 99):.2f} ms | {np.median(enc) * 1e3:.2f} ms | {size / 1024:.0f} KiB |"
        )

    if args.browser:
        import threading

        from chromium import launch
        from playwright import sync_api

        stop = threading.Event()

        def pusher() -> None:
            nonlocal t
            while not stop.is_set():
                for _ in range(10):  # 50 Hz of samples, pushed at 5 Hz
                    t += 1.0 / tel.trace_rate_hz
                    _append(tel, t, rng)
                panel.update()
                stop.wait(0.2)

        with sync_api.sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": 1280, "height": 900})
            page.set_default_timeout(120_000)
            page.goto(f"http://127.0.0.1:{port}")
            page.locator(".uplot").nth(1).wait_for()
            page.add_style_tag(content="canvas:not(.uplot canvas) { display: none !important; }")
            pids = _chromium_pids()
            print("\n| joints | window | chromium CPU (% of a core) at 5 Hz pushes |")
            print("|---|---|---|")
            th = threading.Thread(target=pusher, daemon=True)
            th.start()
            for n_joints, window in [*cases, (0, "")]:  # last: the same page with no pushes
                if n_joints == 0:
                    stop.set()
                    th.join()
                else:
                    show(n_joints, window)
                time.sleep(2.0)
                c0, w0 = _cpu_s(pids), time.monotonic()
                time.sleep(args.seconds)
                pct = 100 * (_cpu_s(pids) - c0) / (time.monotonic() - w0)
                print(f"| {n_joints or '(no pushes)'} | {window or '-'} | {pct:.0f} % |")
            stop.set()
            th.join()
            browser.close()
    tel.close()
    server.stop()
    session.close()


if __name__ == "__main__":
    main()
