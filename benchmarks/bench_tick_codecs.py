"""The per-packet and per-tick pieces that session 10 compiled (issue 17 part 2), numpy against C.

- the emulator's present values (``BusPhysics._present`` and the packing of every servo for a
  read): ``physics_core="numpy"`` against ``"c"``, on each shipped rig's follower bus;
- the bus's goal encoding (``agents.dynamixel.goal_codec``): ``encode_reference`` against the
  compiled ``encode`` for Goal Position and Goal Current of the Koch follower's six joints;
- an idle ``igbt emulate`` process's CPU (nothing connected): what its serving loop's wake-ups cost.

Both sides run alternating blocks in the same run, so a change of the machine's load hits both;
figures are the median and the least over the blocks, in microseconds of ``thread_time``.

Usage:
    .venv/bin/python benchmarks/bench_tick_codecs.py [--repeats 5] [--idle-s 8]
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from agents.config import load_rig
from agents.dynamixel import goal_codec
from agents.dynamixel.bus import DynamixelBus
from agents.resources import shipped_config
from agents.sim.from_config import build_emulator

N = 2000
RIGS = (("koch", "follower"), ("xm430_pair", "follower"), ("aloha", "left_follower"))


def _timed(fn, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t = time.thread_time()
        for _ in range(N):
            fn()
        out.append((time.thread_time() - t) / N * 1e6)
    return out


def _read_all(ph, servos: range) -> None:
    ph.invalidate_present()
    for k in servos:
        ph.publish(k)


def present(repeats: int) -> None:
    for rig_name, arm in RIGS:
        rig = load_rig(shipped_config(rig_name))
        runs: dict[str, list[float]] = {"numpy": [], "c": []}
        emus = {core: build_emulator(rig, arm, physics_core=core, clock="manual") for core in runs}
        for _ in range(repeats):
            for core, emu in emus.items():
                runs[core] += _timed(functools.partial(_read_all, emu.physics, range(len(emu.servos))), 1)
        line = ", ".join(f"{c} {statistics.median(v):.1f} (least {min(v):.1f})" for c, v in runs.items())
        print(f"present values, {rig_name} {arm} ({len(emus['c'].servos)} servos): {line} us")


def goals(repeats: int) -> None:
    rig = load_rig(shipped_config("koch"))
    bus = DynamixelBus(rig.arm("follower").bus)  # not connected: the encoding only
    bus._current_limit_raw[:] = 500
    bus._pwm_limit_raw[:] = 885
    bus._pos_limit_raw[1] = 4095
    codecs = bus._codecs()
    q, i = np.full(bus.n, 0.1), np.full(bus.n, 0.3)
    sides = {"numpy": goal_codec.encode_reference, "c": goal_codec.encode}
    runs: dict[str, list[float]] = {k: [] for k in sides}
    for _ in range(repeats):
        for side, enc in sides.items():

            def both(enc=enc) -> None:
                enc(codecs["goal_position"], q, bus._wire)
                enc(codecs["goal_current"], i, bus._wire)

            runs[side] += _timed(both, 1)
    line = ", ".join(f"{c} {statistics.median(v):.1f} (least {min(v):.1f})" for c, v in runs.items())
    print(f"goal encoding, koch follower (Goal Position + Goal Current, 6 joints): {line} us")


def idle(seconds: float) -> None:
    tick = os.sysconf("SC_CLK_TCK")
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "idle.pty"
        config = str(shipped_config("xm430_pair"))
        cmd = [sys.executable, "-m", "server.cli", "emulate", "--config", config, "--arm", "follower"]
        proc = subprocess.Popen([*cmd, "--link", str(link)], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        try:
            time.sleep(4.0)
            with open(f"/proc/{proc.pid}/stat") as f:
                a = sum(int(x) for x in f.read().rsplit(")", 1)[1].split()[11:13])
            time.sleep(seconds)
            with open(f"/proc/{proc.pid}/stat") as f:
                b = sum(int(x) for x in f.read().rsplit(")", 1)[1].split()[11:13])
        finally:
            proc.terminate()
            proc.wait(10)
    print(f"idle igbt emulate, xm430 follower at 2 kHz: {100.0 * (b - a) / tick / seconds:.1f} % of a core")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--idle-s", type=float, default=8.0)
    a = p.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    present(a.repeats)
    goals(a.repeats)
    idle(a.idle_s)
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
