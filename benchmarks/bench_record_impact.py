"""Does recording slow the control loop? Loop rate and latency without and with `igbt record`.

Runs `igbt demo --no-ui` on the emulated xm430_pair (as bench_ui_impact.py does), then
``--rounds`` rounds of two phases of ``--seconds`` each: no recorder, then `igbt record`
writing 50 fps frames and the rig's synthetic 320x240 camera (the rig's `[recording] codec`,
h264 by default) into a fresh dataset.
Prints, per phase, the median / p99 / p1 of each agent's achieved loop rate
(ArmState.tick_rate_hz), the leader's end-to-end latency and the coordinator's command
rate, and the recorder's CPU share. Goal: the same within noise.

    .venv/bin/python benchmarks/bench_record_impact.py [--seconds 8] [--rounds 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "support"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_ui_impact import StateLog, cpu_s, free_port, report
from ui_rig import lenient_config, start_demo

from agents.config import load_rig
from server.launcher import Child, igbt_argv

CONFIG = ROOT / "configs" / "xm430_pair.toml"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=8.0, help="length of each phase")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (background drift cancels)")
    args = ap.parse_args()
    rig = load_rig(CONFIG)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tmp = tempfile.TemporaryDirectory(prefix="igbt-bench-rec-")
    config = lenient_config(CONFIG, Path(tmp.name))
    demo = start_demo(config, endpoint, "--no-ui")
    print(
        f"Recording impact on the emulated xm430_pair (agents at {rig.arm('leader').rate_hz:g} Hz), "
        f"{args.rounds} rounds of {args.seconds:g} s per phase; dataset 50 fps + camera "
        f"{rig.cameras['scene'].width_px}x{rig.cameras['scene'].height_px}",
        flush=True,
    )
    log = rec = None
    phases: dict[str, list[dict]] = {"no recorder": [], "recording": []}
    cpu: list[float] = []
    try:
        log = StateLog(rig, endpoint)
        time.sleep(3.0)
        for k in range(args.rounds):
            phases["no recorder"].append(log.phase(args.seconds))
            rec = Child(
                "record",
                igbt_argv(
                    "record",
                    "--config",
                    str(config),
                    "--dataset",
                    str(Path(tmp.name) / f"ds{k}"),
                    "--task",
                    "bench",
                    "--no-keyboard",
                    "--episode-time",
                    str(args.seconds + 4),
                    "--connect",
                    endpoint,
                ),
                lambda line: "recording episode" in line,
                echo=False,
            )
            rec.wait_ready(60)
            time.sleep(1.0)
            c0 = cpu_s([rec.proc.pid])
            phases["recording"].append(log.phase(args.seconds))
            cpu.append(cpu_s([rec.proc.pid]) - c0)
            rec.stop()
            rec = None
            time.sleep(1.0)
            if demo.proc.poll() is not None:
                print("igbt demo exited during the benchmark:\n" + "\n".join(demo.lines[-15:]))
                return 1
    finally:
        if log is not None:
            log.close()
        if rec is not None:
            rec.stop()
        demo.stop(timeout_s=20)
        tmp.cleanup()
    for name, runs in phases.items():
        merged = {key: np.concatenate([r[key] for r in runs]) for key in runs[0]}
        per_round = ", ".join(f"{np.median(r['leader rate']):.0f}" for r in runs)
        report(name, merged, args.seconds * len(runs), extra=f"  leader rate median per round: {per_round} Hz")
    print(f"  CPU: recorder {100 * sum(cpu) / (args.seconds * len(cpu)):.0f} % of a core")
    return 0


if __name__ == "__main__":
    sys.exit(main())
