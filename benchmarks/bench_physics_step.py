"""Cost of one emulated bus's physics step, BusPhysics.step: the numpy reference and the compiled core.

Issue 17 part 2: the emulator runs this at its edge rate (``sim.edge_rate_hz``: 2 kHz for the
xm430 pair, 500 Hz for Koch and ALOHA), so its cost per step times the rate is the emulator's
CPU floor. For each rig's bus both implementations are built alike: torque on, every servo
moving towards a goal ``--offset`` ticks away (default -150: free motion, off the URDF limits
and the obstacles; +300 presses Koch's follower into a joint limit, -300 onto its block), a
profile on the first servo. They are stepped in alternating blocks in the same run, so a change
of the machine's load hits both. Each step is timed alone; the figures are the median and p99
over all blocks. For the URDF worlds the world's own step (pinocchio, Python) is timed alone
too: it stays Python, and it is most of what is left.

Usage:
    .venv/bin/python benchmarks/bench_physics_step.py [--steps 2000] [--repeats 5] [--offset -150]
"""

from __future__ import annotations

import argparse
import functools
import platform
import time
from pathlib import Path

import numpy as np

from agents.config import load_rig
from agents.resources import shipped_config
from agents.sim.emulator import Emulator
from agents.sim.from_config import build_emulator
from agents.sim.physics import PhysicsCore

CORES: tuple[PhysicsCore, ...] = ("numpy", "c")
CASES = [("xm430_pair", "follower"), ("koch", "follower"), ("koch", "leader"), ("aloha", "left_follower")]


def build(rig: str, arm: str, core: PhysicsCore, offset: int) -> Emulator:
    emu = build_emulator(load_rig(shipped_config(rig)), arm, clock="manual", physics_core=core)
    assert emu.physics.implementation == core, f"{core} is not available: {emu.physics.implementation}"
    for k, s in enumerate(emu.servos):
        if k == 0:
            emu.write_register(s.dxl_id, "profile_velocity", 100)
        emu.write_register(s.dxl_id, "torque_enable", 1)
        emu.write_register(s.dxl_id, "goal_position", emu.read_register(s.dxl_id, "present_position") + offset)
    for _ in range(200):  # warm-up: caches, the first contact checks
        emu.physics.step()
    return emu


def time_block(fn, steps: int) -> np.ndarray:
    """Per-call wall time in microseconds."""
    out = np.empty(steps)
    clock = time.perf_counter_ns
    for i in range(steps):
        t0 = clock()
        fn()
        out[i] = (clock() - t0) * 1e-3
    return out


def loadavg() -> str:
    path = Path("/proc/loadavg")
    return " ".join(path.read_text().split()[:3]) if path.exists() else "n/a"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=2000, help="steps per block (default 2000)")
    parser.add_argument("--repeats", type=int, default=5, help="blocks per implementation (default 5)")
    parser.add_argument("--offset", type=int, default=-150, help="goal minus start, ticks (default -150)")
    args = parser.parse_args()
    print(f"{platform.node()} {platform.machine()}, Python {platform.python_version()}; load average {loadavg()}")
    print(
        f"{args.repeats} blocks of {args.steps} steps per implementation, alternating, goal offset {args.offset} ticks"
    )
    print(f"{'bus':24s} {'servos':>6s} {'rate':>6s} {'numpy p50':>10s} {'p99':>7s} {'core p50':>9s} {'p99':>7s} "
          f"{'speed-up':>8s} {'world alone p50':>16s}")  # fmt: skip
    for rig, arm in CASES:
        emus = {core: build(rig, arm, core, args.offset) for core in CORES}
        times: dict[str, list[np.ndarray]] = {core: [] for core in emus}
        for _ in range(args.repeats):
            for core, emu in emus.items():
                times[core].append(time_block(emu.physics.step, args.steps))
        ph = emus["c"].physics
        world_s = "(in the core)"
        if ph._core_world is False:  # a Python world: time its step alone, on the core's torques
            ph.step()
            step = functools.partial(ph.world.step, ph._torque_n_m.copy(), ph.dt_s, ph._damping_n_m_s_per_rad.copy())
            world_s = f"{np.median(time_block(step, args.steps)):.1f}"
        ref_us, core_us = np.concatenate(times["numpy"]), np.concatenate(times["c"])
        ref_p50, core_p50 = float(np.median(ref_us)), float(np.median(core_us))
        print(
            f"{rig + ' ' + arm:24s} {ph.n:6d} {1 / ph.dt_s:6.0f} {ref_p50:10.1f} {np.percentile(ref_us, 99):7.1f} "
            f"{core_p50:9.1f} {np.percentile(core_us, 99):7.1f} {ref_p50 / core_p50:7.0f}x {world_s:>16s}",
            flush=True,
        )
    print(f"load average after: {loadavg()}")


if __name__ == "__main__":
    main()
