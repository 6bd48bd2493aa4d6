"""Bus driver throughput: one (Fast) Sync Read + one Sync Write per exchange, 6-motor arm, emulated pty.

Two runs:
1. wire timing off: how many read+write exchanges per second the driver, the real
   dynamixel-sdk and the emulator manage over the pty (goal: well over 1 kHz);
2. wire timing on at 4 Mbps with Return Delay Time 0: the measured rate divided by
   the wire-limited rate computed from the packet sizes (goal: >= 0.8).

Note: the emulator's wire timing paces each reply (after the instruction that asked
for it); a Sync Write, which has no reply, occupies no emulated bus time, so the
emulated exchange is shorter than the wire-limited one used for the ratio.

Prints median and p99 per exchange. Usage:
    .venv/bin/python benchmarks/bench_bus.py [--seconds 3] [--motors 6]
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import platform
import time

import numpy as np

from agents.dynamixel.bus import DynamixelBus
from agents.dynamixel.config import BusConfig, JointConfig
from agents.dynamixel.modes import OperatingMode
from agents.dynamixel.table import get_model
from agents.sim.emulator import Emulator, ServoSpec

MODEL = "XM430-W350"
BAUD = 4_000_000


def wire_bytes(n: int, read_len: int, write_len: int, fast: bool) -> dict[str, int]:
    """Bytes on the wire for one exchange (Protocol 2.0, no byte stuffing)."""
    read_inst = 14 + n  # header..inst, addr, len, n IDs, CRC
    # fast: one packet (ERR ID DATA CRC per motor); otherwise one status packet per motor
    reply = 8 + n * (read_len + 4) if fast else n * (11 + read_len)
    write = 14 + n * (1 + write_len)  # no reply to a Sync Write
    return {"read instruction": read_inst, "read reply": reply, "sync write": write, "total": read_inst + reply + write}


def _serve(n: int, wire_timing: bool, conn) -> None:
    """Child process: the emulated bus, like real motors outside the driver's process."""
    servos = [ServoSpec(dxl_id=k + 1, model=MODEL, joint_index=k) for k in range(n)]
    with Emulator(servos, world=None, baud_rate_bps=BAUD, wire_timing=wire_timing) as emu:
        for k in range(n):
            emu.write_register(k + 1, "return_delay_time", 0)
        conn.send(emu.port_path)
        conn.recv()  # until the parent is done


@contextlib.contextmanager
def emulated_bus(n: int, wire_timing: bool, separate_process: bool):
    """Port path of an emulated n-motor bus (in a child process or a thread here)."""
    if not separate_process:
        servos = [ServoSpec(dxl_id=k + 1, model=MODEL, joint_index=k) for k in range(n)]
        with Emulator(servos, world=None, baud_rate_bps=BAUD, wire_timing=wire_timing) as emu:
            for k in range(n):
                emu.write_register(k + 1, "return_delay_time", 0)
            yield emu.port_path
        return
    parent, child = multiprocessing.Pipe()
    proc = multiprocessing.get_context("fork").Process(target=_serve, args=(n, wire_timing, child))
    proc.start()
    try:
        yield parent.recv()
    finally:
        parent.send("stop")
        proc.join(10)


def run(n: int, seconds: float, wire_timing: bool, separate_process: bool = True, fast: bool = True) -> dict:
    joints = tuple(JointConfig(name=f"j{k + 1}", dxl_id=k + 1, model=MODEL) for k in range(n))
    with emulated_bus(n, wire_timing, separate_process) as port_path:
        cfg = BusConfig(port=port_path, joints=joints, baud_rate_bps=BAUD, use_fast_sync_read=fast)
        with DynamixelBus(cfg) as bus:
            bus.set_operating_mode(OperatingMode.CURRENT_BASED_POSITION)
            q = bus.read().q_rad
            limit = np.full(n, 0.5)
            for _ in range(50):  # warm-up
                bus.write(q_rad=bus.read().q_rad, current_a=limit)
            durations = []
            t_end = time.perf_counter() + seconds
            while time.perf_counter() < t_end:
                t0 = time.perf_counter_ns()
                state = bus.read()
                bus.write(q_rad=q, current_a=limit)
                durations.append(time.perf_counter_ns() - t0)
            del state
            stats = bus.stats()
            fast = bus.fast_sync_read
            read_len = bus._read.length
    d = np.array(durations) / 1e3
    sizes = wire_bytes(n, read_len, 18, fast)  # position + current: addresses 102..119
    wire_s = sizes["total"] * 10 / BAUD
    return {
        "n": len(d),
        "median_us": float(np.median(d)),
        "p99_us": float(np.percentile(d, 99)),
        "rate_hz": len(d) / (d.sum() / 1e6),
        "wire_rate_hz": 1 / wire_s,
        "sizes": sizes,
        "fast": fast,
        "retries": stats.retries,
        "errors": stats.timeouts + stats.corrupt,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--motors", type=int, default=6)
    args = ap.parse_args()
    print(
        f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}; model {MODEL}; fast sync read firmware >= "
        f"{get_model(MODEL).fast_sync_read_min_firmware}"
    )
    for wire, separate, fast in ((False, True, True), (True, True, True), (False, False, True), (True, True, False)):
        r = run(args.motors, args.seconds, wire, separate, fast)
        label = (
            f"wire timing {'on at 4 Mbps, RDT 0' if wire else 'off'}, emulator "
            f"{'in its own process' if separate else 'in a thread of this process'}"
        )
        print(
            f"{label}: {r['n']} exchanges ({'fast ' if r['fast'] else ''}sync read + sync write, "
            f"{args.motors} motors): {r['rate_hz']:.0f} /s, median {r['median_us']:.0f} us, "
            f"p99 {r['p99_us']:.0f} us, retries {r['retries']}, errors {r['errors']}"
        )
        if wire:
            s = r["sizes"]
            print(
                f"  wire bytes per exchange: {s}; wire-limited rate {r['wire_rate_hz']:.0f} /s "
                f"({1e6 / r['wire_rate_hz']:.0f} us); ratio measured/wire-limited rate "
                f"{r['rate_hz'] / r['wire_rate_hz']:.2f} (by the median exchange "
                f"{1e6 / r['wire_rate_hz'] / r['median_us']:.2f})"
            )


if __name__ == "__main__":
    main()
