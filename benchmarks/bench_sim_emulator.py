"""Emulator throughput through the unchanged dynamixel-sdk: 6-servo Sync Read + Sync Write.

One exchange = GroupSyncRead of Present Current..Position (126, 10 bytes) from six
XM430-W350 plus a GroupSyncWrite of Goal Position to all six, wire timing off.
Three set-ups:

- ``thread``: the emulator as a thread in the client's process (what the tests do;
  client and emulator share one GIL);
- ``thread/fast``: the same with ``GroupSyncRead.fastSyncRead``;
- ``process``: ``igbt emulate --rig arm6`` in its own process (what a rig uses).

Prints exchanges per second, median and p99 per exchange. Usage:
    .venv/bin/python benchmarks/bench_sim_emulator.py [--seconds 3]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, GroupSyncWrite, PacketHandler, PortHandler

from agents.sim.emulator import Emulator, ServoSpec

IDS = list(range(1, 7))
BAUD = 1_000_000


def run_client(path: str, seconds: float, fast: bool) -> tuple[np.ndarray, int]:
    """The exchange times (s) and the number of failed exchanges."""
    port = PortHandler(path)
    assert port.openPort() and port.setBaudRate(BAUD), f"cannot open {path}"
    ph = PacketHandler(2.0)
    for i in IDS:
        for _ in range(5):  # retried: a loaded machine can stall one transaction
            pos, res, _ = ph.read4ByteTxRx(port, i, 132)
            if (
                res == COMM_SUCCESS
                and ph.write4ByteTxRx(port, i, 116, pos)[0] == COMM_SUCCESS
                and ph.write1ByteTxRx(port, i, 64, 1)[0] == COMM_SUCCESS
            ):
                break
        else:
            raise SystemExit(f"servo {i} on {path} does not answer")
    sr = GroupSyncRead(port, ph, 126, 10)
    sw = GroupSyncWrite(port, ph, 116, 4)
    for i in IDS:
        sr.addParam(i)
        sw.addParam(i, (2048).to_bytes(4, "little"))
    read = sr.fastSyncRead if fast else sr.txRxPacket
    times = []
    failures = 0
    end = time.perf_counter() + seconds
    while True:
        t0 = time.perf_counter()
        if t0 > end:
            break
        if read() != COMM_SUCCESS:  # an SDK timeout (35 ms) when the machine stalls us
            failures += 1
            continue
        goal = sr.getData(1, 132, 4)
        for i in IDS:
            sw.changeParam(i, goal.to_bytes(4, "little"))
        assert sw.txPacket() == COMM_SUCCESS
        times.append(time.perf_counter() - t0)
    port.closePort()
    return np.asarray(times), failures


def report(label: str, t: np.ndarray, failures: int) -> None:
    print(
        f"{label:12s} {len(t) / t.sum():8.0f} exchanges/s   median {np.median(t) * 1e6:6.0f} us   "
        f"p99 {np.percentile(t, 99) * 1e6:6.0f} us   (n={len(t)}, failed {failures})",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    print(
        f"6 x XM430-W350, Sync Read 126+10 bytes + Sync Write 116+4 bytes, wire timing off, {os.cpu_count()} CPUs",
        flush=True,
    )
    with Emulator([ServoSpec(dxl_id=i) for i in IDS], baud_rate_bps=BAUD) as emu:
        report("thread", *run_client(emu.port_path, args.seconds, fast=False))
        report("thread/fast", *run_client(emu.port_path, args.seconds, fast=True))
        skipped = emu.stats["skipped_steps"]
    print(f"             (physics steps skipped by bounded catch-up: {skipped})")
    with tempfile.TemporaryDirectory() as tmp:
        link = os.path.join(tmp, "arm6")
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "server.cli",
                "emulate",
                "--rig",
                "arm6",
                "--arm",
                "leader",
                "--link",
                link,
                "--baud",
                str(BAUD),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert proc.stdout is not None
            path = proc.stdout.readline().strip()
            report("process", *run_client(path, args.seconds, fast=False))
            report("process/fast", *run_client(path, args.seconds, fast=True))
        finally:
            proc.terminate()
            proc.wait(timeout=10)


if __name__ == "__main__":
    main()
