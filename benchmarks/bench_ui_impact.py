"""Does the browser UI slow the control loop? Loop rate and latency without and with it.

Runs `igbt demo --no-ui` on the emulated xm430_pair (at nice -10 as root, with a
larger bus error budget per tick: tests/support/ui_rig.py), then ``--rounds`` rounds of four
phases of ``--seconds`` each, reading every ArmState and CoordinatorStatus over Zenoh:

1. no UI process;
2. page open, before: `igbt ui` with the update rates it had before issue 18 part 1
   (:data:`LEGACY_UI`: poses at 30 Hz on any change, traces at 10 Hz, shadows) and a connected headless
   chromium (Playwright; the 3D view, the traces and the status all live; chromium at nice +10,
   tests/support/chromium.py);
3. `igbt ui` with its defaults, no page (page closed);
4. page open, after: the same `igbt ui` with the page open.

``--hog N`` runs N busy loops beside the rig for the whole run (2: both cores loaded).

Prints, per phase, the median and p99 of each agent's achieved loop rate
(ArmState.tick_rate_hz; its p1 too, the low tail is the bad one), the leader's
end-to-end latency (ArmState.latency_ns: follower bus read to leader bus write),
the coordinator's command rate (CoordinatorStatus.rate_hz), the CPU used by
the UI process and the browser (its median and p99 of per-second samples). Goal: the rig's rates
with the page open within 5 % of the same load without it.

    .venv/bin/python benchmarks/bench_ui_impact.py [--seconds 8] [--rounds 3] [--hog 2]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "support"))

from chromium import CHROMIUM, browser_pids, launch
from ui_rig import lenient_config, start_demo

from agents import messages as wire
from agents.config import load_rig
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import Child, igbt_argv

CONFIG = ROOT / "configs" / "xm430_pair.toml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of processes and their children (from /proc)."""
    total = 0.0
    tick = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += sum(int(x) for x in fields[11:15]) / tick  # utime stime cutime cstime
    return total


class StateLog:
    def __init__(self, rig, endpoint: str) -> None:
        self.session = open_session(ZenohConfig(mode="client", connect=(endpoint,)))
        self.rows: list[tuple[str, float, float]] = []  # (arm, tick_rate_hz, latency_ms)
        self.cmd_rates: list[float] = []
        self.recording = False
        sdec, cdec = wire.WireDecoder(wire.ArmState), wire.WireDecoder(wire.CoordinatorStatus)

        def on_state(sample):
            m = sdec.try_decode(sample.payload.to_bytes())
            if m is not None and self.recording:
                self.rows.append((m.arm, m.tick_rate_hz, m.latency_ns / 1e6 if m.latency_ns >= 0 else np.nan))

        def on_status(sample):
            m = cdec.try_decode(sample.payload.to_bytes())
            if m is not None and self.recording:
                self.cmd_rates.append(m.rate_hz)

        self.subs = [
            self.session.declare_subscriber(wire.key(rig.name, "*", "state"), on_state),
            self.session.declare_subscriber(wire.key(rig.name, "coordinator", "status"), on_status),
        ]

    def phase(self, seconds: float) -> dict:
        self.rows, self.cmd_rates = [], []
        self.recording = True
        time.sleep(seconds)
        self.recording = False
        out = {}
        for arm in ("leader", "follower"):
            rates = np.array([r for a, r, _ in self.rows if a == arm])
            out[f"{arm} rate"] = rates
        lat = np.array([lat for a, _, lat in self.rows if a == "leader"])
        out["leader latency"] = lat[np.isfinite(lat)]
        out["command rate"] = np.array(self.cmd_rates)
        return out

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def fmt(name: str, v: np.ndarray, unit: str) -> str:
    if v.size == 0:
        return f"  {name:<16} no samples"
    low = f", p1 {np.percentile(v, 1):.1f}" if "rate" in name else ""
    return (
        f"  {name:<16} median {np.median(v):8.2f} {unit}, p99 {np.percentile(v, 99):8.2f} {unit}{low}"
        f"  ({v.size} samples)"
    )


LEGACY_UI = (
    "--scene-rate", "30", "--trace-rate", "10", "--pose-threshold", "0",
    "--slowed-scene-rate", "30", "--slowed-trace-rate", "10", "--shadows",
)  # fmt: skip
"""`igbt ui` as it was before issue 18 part 1: poses at 30 Hz on any 0.1 mrad change, traces at 10 Hz, shadows,
no slow-down while the rig sags (the banner aside, which costs nothing while the rig keeps its rate)."""

PHASES = ("no UI", "UI, no page", "page open, before", "page open, after")


def start_hogs(n: int) -> list[subprocess.Popen]:
    """``n`` busy loops (``python -c 'while True: pass'``) at normal priority: a loaded machine."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def cpu_samples(pids_fn, seconds: float, period_s: float = 1.0) -> tuple[np.ndarray, float]:
    """Per-``period_s`` CPU of the processes ``pids_fn()`` (% of a core) over ``seconds``; and the total seconds."""
    out, total = [], 0.0
    end = time.monotonic() + seconds
    prev, t_prev = cpu_s(pids_fn()), time.monotonic()
    while time.monotonic() < end:
        time.sleep(min(period_s, max(end - time.monotonic(), 0.01)))
        now, t_now = cpu_s(pids_fn()), time.monotonic()
        d = max(now - prev, 0.0)
        out.append(100 * d / max(t_now - t_prev, 1e-3))
        total += d
        prev, t_prev = now, t_now
    return np.array(out), total


def measure(rec: StateLog, seconds: float, pids_fn=None) -> tuple[dict, np.ndarray, float]:
    """One phase: the rig's figures and, with ``pids_fn``, the browser's CPU sampled each second."""
    if pids_fn is None:
        return rec.phase(seconds), np.array([]), 0.0
    box: dict = {}
    th = threading.Thread(target=lambda: box.update(stats=rec.phase(seconds)))
    th.start()
    samples, total = cpu_samples(pids_fn, seconds)
    th.join()
    return box["stats"], samples, total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=8.0, help="length of each phase")
    ap.add_argument(
        "--rounds",
        type=int,
        default=3,
        help="rounds of the phases, interleaved so that background load drifts cancel",
    )
    ap.add_argument("--hog", type=int, default=0, help="busy loops to run beside the rig (2: both cores)")
    args = ap.parse_args()
    rig = load_rig(CONFIG)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tmp = tempfile.TemporaryDirectory(prefix="igbt-bench-ui-")
    config = lenient_config(CONFIG, Path(tmp.name))
    demo = start_demo(config, endpoint, "--no-ui")
    print(
        f"UI impact on the emulated xm430_pair (agents at {rig.arm('leader').rate_hz:g} Hz), "
        f"{args.rounds} rounds of {args.seconds:g} s per phase, {args.hog} CPU hog(s), "
        f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f} at start",
        flush=True,
    )
    ui = rec = None
    hogs: list[subprocess.Popen] = []
    phases: dict[str, list[dict]] = {name: [] for name in PHASES}
    cpu: dict[str, list[float]] = {name: [] for name in PHASES}
    browser_cpu: dict[str, list[np.ndarray]] = {name: [] for name in PHASES}
    browser_total: dict[str, float] = dict.fromkeys(PHASES, 0.0)
    has_browser = os.path.exists(CHROMIUM)

    def start_ui(*extra: str) -> tuple[Child, int]:
        port = free_port()
        child = Child(
            "ui",
            igbt_argv("ui", "--config", str(config), "--port", str(port), "--connect", endpoint, *extra),
            lambda line: line.startswith("[ui] serving"),
            echo=False,
        )
        child.wait_ready(90)
        time.sleep(2.0)
        return child, port

    def with_page(rec: StateLog, name: str, child: Child, port: int) -> None:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as p:
            browser = launch(p)
            page = browser.new_page(viewport={"width": 1280, "height": 760})
            page.set_default_timeout(60_000)
            page.goto(f"http://127.0.0.1:{port}")
            page.get_by_role("button", name="STOP", exact=True).wait_for()
            time.sleep(3.0)
            c0 = cpu_s([child.proc.pid])
            stats, samples, total = measure(rec, args.seconds, browser_pids)
            phases[name].append(stats)
            cpu[name].append(cpu_s([child.proc.pid]) - c0)
            browser_cpu[name].append(samples)
            browser_total[name] += total
            browser.close()

    try:
        rec = StateLog(rig, endpoint)
        hogs = start_hogs(args.hog)
        time.sleep(3.0)  # settle
        for _ in range(args.rounds):
            phases["no UI"].append(rec.phase(args.seconds))
            if has_browser:
                ui, port = start_ui(*LEGACY_UI)
                with_page(rec, "page open, before", ui, port)
                ui.stop()
                ui = None
                time.sleep(1.0)
            ui, port = start_ui()
            c0 = cpu_s([ui.proc.pid])
            phases["UI, no page"].append(rec.phase(args.seconds))
            cpu["UI, no page"].append(cpu_s([ui.proc.pid]) - c0)
            if has_browser:
                with_page(rec, "page open, after", ui, port)
            ui.stop()
            ui = None
            time.sleep(1.0)
            if demo.proc.poll() is not None:
                print("igbt demo exited during the benchmark:\n" + "\n".join(demo.lines[-15:]))
                return 1
    finally:
        for h in hogs:
            h.kill()
            h.wait()
        if rec is not None:
            rec.close()
        if ui is not None:
            ui.stop()
        demo.stop(timeout_s=20)
        tmp.cleanup()
    for name, runs in phases.items():
        if not runs:
            print(f"{name}: skipped ({CHROMIUM} is absent)")
            continue
        merged = {k: np.concatenate([r[k] for r in runs]) for k in runs[0]}
        per_round = ", ".join(f"{np.median(r['leader rate']):.0f}" for r in runs)
        samples = np.concatenate(browser_cpu[name]) if browser_cpu[name] else np.array([])
        report(
            name,
            merged,
            args.seconds * len(runs),
            sum(cpu[name]) if cpu[name] else None,
            browser_total[name] if samples.size else None,
            extra=f"  leader rate median per round: {per_round} Hz",
            browser_samples=samples,
        )
    return 0


def report(
    name: str,
    stats: dict,
    seconds: float,
    ui_cpu: float | None = None,
    browser_cpu: float | None = None,
    extra: str = "",
    browser_samples: np.ndarray | None = None,
) -> None:
    print(f"{name}:")
    print(fmt("leader rate", stats["leader rate"], "Hz"))
    print(fmt("follower rate", stats["follower rate"], "Hz"))
    print(fmt("leader latency", stats["leader latency"], "ms"))
    print(fmt("command rate", stats["command rate"], "Hz"))
    if ui_cpu is not None:
        line = f"  CPU: UI process {100 * ui_cpu / seconds:.0f} % of a core"
        if browser_cpu is not None:
            line += f", chromium {100 * browser_cpu / seconds:.0f} % of a core"
        else:
            line += ", no chromium"
        print(line)
    if browser_samples is not None and browser_samples.size:
        print(fmt("chromium CPU", browser_samples, "% "))
    if extra:
        print(extra)
    sys.stdout.flush()


if __name__ == "__main__":
    sys.exit(main())
