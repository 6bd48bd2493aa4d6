"""Emulator answer time, with and without a CPU hog on every core (issue 14, item 5).

Serves the koch follower (six servos, the URDF world, 1 Mbps, 500 Hz physics) the way
``igbt emulate --rig koch --arm follower`` does (the Emulator class built from the rig
config, in a process of its own) and drives it with the unchanged dynamixel-sdk, as an
outside client would: every cycle one Ping (IDs 1..6 in turn), one Sync Read of addresses
126..135 from all six servos and one Sync Write of Goal Position to all six (a slow sine,
torque on, so the physics has work to do), then a sleep to the next cycle (500 Hz).

Two answer times per Ping or Sync Read, both from the moment just before the SDK builds
the instruction (``time.monotonic``, one clock for both processes):

- *written*: until the emulator has written the answer to the pty (its own process
  records the time of every write; an instruction's answer is the last write before the
  SDK held it). This is the issue's figure: answers within 2 ms of the instruction.
- *received*: until the SDK holds the last answer (adds the pty's hand-over and the
  client's own wake-up). A transaction the SDK gives up on (its timeout: 10 bits per byte
  at the baud + 2 * 16 ms + 2 ms, about 34 ms) counts as over 34 ms.

The same client also drives a *floor*: a bare responder on a pty that answers these
instructions with canned status packets and runs no physics. It shows what the machine's
pty path costs under the same load (the kernel hands pty bytes on through a work queue,
whose kernel thread competes with the hogs for the CPU): the best any emulator on a pty
could do there.

Each run is repeated with ``--hog`` CPU hogs beside it (busy-loop Python processes, or
``stress-ng --cpu N`` with ``--stress-ng``), one per core by default. Prints, per run,
median, p99 and max answer time and the fraction of answers later than 2 ms and 34 ms.

Usage:
    .venv/bin/python benchmarks/bench_emulator_answer.py [--seconds 10] [--hog 2] [--stress-ng]
        [--rig koch --arm follower] [--baud BPS] [--edge-hz HZ] [--client sdk|agent] [--period-ms 2]

``--rig arm6 --arm leader --baud 1000000`` is the built-in bus of six XM430-W350 at the
emulator's default 2 kHz edge rate (no URDF; about twice koch's physics CPU).
``--client sdk`` (default) is dynamixel-sdk's own PortHandler, which spins on a non-blocking
read while it waits; ``--client agent`` is this project's LockedPortHandler, which waits in
select() (what ``igbt agent`` uses).
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from dynamixel_sdk import (
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

IDS = list(range(1, 7))
TIMEOUT_MS = 34.0


# ---- the served side (a process of its own) --------------------------------------------
def _serve_until_sigterm(port, link: str, trace: str, loop, summary=None) -> None:
    """Record the time of every write to ``port`` (when it hands the answer to the kernel), symlink ``link``,
    print it, run ``loop(stop)`` until SIGTERM, then dump ``{"writes": [...], "summary": summary()}`` to ``trace``."""
    writes: list[float] = []
    write = port.write

    def timed_write(data: bytes) -> None:
        writes.append(time.monotonic())  # before: the client may hold the answer before write() returns
        write(data)

    port.write = timed_write
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    os.symlink(port.path, link)
    print(link, flush=True)
    try:
        loop(stop)
    finally:
        os.unlink(link)
        Path(trace).write_text(json.dumps({"writes": writes, "summary": summary() if summary else ""}))


def serve_emulator(args: argparse.Namespace) -> None:
    """The rig's arm as ``igbt emulate`` serves it (rig config, or a built-in bus)."""
    config = ROOT / "configs" / f"{args.rig}.toml"
    if config.is_file():
        from agents.config import load_rig
        from agents.sim.from_config import build_emulator

        overrides = {}
        if args.baud:
            overrides["baud_rate_bps"] = args.baud
        if args.edge_hz:
            overrides["edge_rate_hz"] = args.edge_hz
        emu = build_emulator(load_rig(str(config)), args.arm, **overrides)
    else:
        from agents.sim.emulator import Emulator
        from agents.sim.rigs import get_rig

        emu = Emulator(
            list(get_rig(args.rig).arm(args.arm).servos),
            baud_rate_bps=args.baud or 57600,
            edge_rate_hz=args.edge_hz or 2000.0,
        )
    emu.start()

    def summary() -> str:
        st = emu.stats
        return (
            f"{st['packets']} packets, {st['replies']} answers, physics {emu.time_s:.1f} s, "
            f"{st['skipped_steps']} steps skipped"
        )

    try:
        _serve_until_sigterm(emu._port, args.serve, args.trace, lambda stop: stop.wait(), summary)
    finally:
        emu.stop()


def serve_floor(args: argparse.Namespace) -> None:
    """Answer Ping / Read / Write / Sync Read at once with canned status packets, no physics."""
    import select

    from agents.sim.protocol import Inst, PacketParser, build_status
    from agents.sim.pty_port import PtyPort

    port = PtyPort()
    parser = PacketParser()
    ping = (1200).to_bytes(2, "little") + bytes((52,))  # XL430-W250, firmware 52

    def loop(stop: threading.Event) -> None:
        while not stop.is_set():
            if not select.select([port.master_fd], [], [], 0.1)[0]:
                continue
            out = []
            for pkt in parser.feed(port.read()):
                if pkt.inst == Inst.PING:
                    out.append(build_status(pkt.dxl_id, 0, ping))
                elif pkt.inst == Inst.READ:
                    out.append(build_status(pkt.dxl_id, 0, bytes(int.from_bytes(pkt.params[2:4], "little"))))
                elif pkt.inst == Inst.WRITE:
                    out.append(build_status(pkt.dxl_id, 0))
                elif pkt.inst == Inst.SYNC_READ:
                    n = int.from_bytes(pkt.params[2:4], "little")
                    out.extend(build_status(i, 0, bytes(n)) for i in pkt.params[4:])
            if out:
                port.write(b"".join(out))

    try:
        _serve_until_sigterm(port, args.serve, args.trace, loop)
    finally:
        port.close()


# ---- the client side ---------------------------------------------------------------------
def start_hogs(n: int, use_stress_ng: bool) -> list[subprocess.Popen]:
    if n <= 0:
        return []
    if use_stress_ng:
        if shutil.which("stress-ng") is None:
            raise SystemExit(
                "--stress-ng: stress-ng is not installed (apt-get install stress-ng), "
                "or leave the flag off for busy-loop Python hogs"
            )
        return [
            subprocess.Popen(
                ["stress-ng", "--cpu", str(n), "--quiet"],
                preexec_fn=_ordinary,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        ]
    return [subprocess.Popen([sys.executable, "-c", "while 1: pass"], preexec_fn=_ordinary) for _ in range(n)]


def _ordinary() -> None:
    """A hog runs at nice 0, ordinary work, whatever the client's own priority (--client-nice)."""
    os.setpriority(os.PRIO_PROCESS, 0, 0)


def stop_all(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def make_port(path: str, client: str) -> PortHandler:
    if client == "agent":
        from agents.dynamixel.port import LockedPortHandler

        return LockedPortHandler(path)
    return PortHandler(path)


def drive(path: str, baud: int, seconds: float, period_s: float, client: str) -> list[tuple[str, float, float]]:
    """Run the client's cycle for ``seconds``. One ``(kind, t0, t1)`` per instruction that wants
    an answer, in order (kind "setup" for the set-up; ``t1`` is inf if the SDK gave up)."""
    port = make_port(path, client)
    assert port.openPort() and port.setBaudRate(baud), f"cannot open {path} at {baud} bps"
    ph = PacketHandler(2.0)
    log: list[tuple[str, float, float]] = []

    def timed(kind: str, fn, *a):
        t0 = time.monotonic()
        out = fn(*a)
        t1 = time.monotonic()
        res = out if isinstance(out, int) else out[1] if len(out) == 3 else out[0]
        log.append((kind, t0, t1 if res == COMM_SUCCESS else math.inf))
        return out

    home = {}
    for i in IDS:
        give_up = time.monotonic() + 15.0
        while time.monotonic() < give_up:  # retried: a loaded machine may stall a transaction
            try:
                pos, res, _ = timed("setup", ph.read4ByteTxRx, port, i, 132)
            except IndexError:  # the SDK indexes a short answer (a late one of a timed-out read)
                continue
            if (
                res == COMM_SUCCESS
                and timed("setup", ph.write4ByteTxRx, port, i, 116, pos)[0] == COMM_SUCCESS
                and timed("setup", ph.write1ByteTxRx, port, i, 64, 1)[0] == COMM_SUCCESS
            ):
                home[i] = pos
                break
        else:
            raise SystemExit(f"servo {i} on {path} does not answer")
    sr = GroupSyncRead(port, ph, 126, 10)
    sw = GroupSyncWrite(port, ph, 116, 4)
    for i in IDS:
        sr.addParam(i)
        sw.addParam(i, int(home[i]).to_bytes(4, "little"))
    t_start = time.monotonic()
    end = t_start + seconds
    k = 0
    next_cycle = t_start
    while time.monotonic() < end:
        timed("ping", ph.ping, port, IDS[k % len(IDS)])
        timed("sync_read", sr.txRxPacket)
        offset = int(200 * math.sin(2 * math.pi * 0.5 * (time.monotonic() - t_start)))  # +-200 ticks, 0.5 Hz
        for j in IDS:
            sw.changeParam(j, int(home[j] + offset).to_bytes(4, "little", signed=True))
        sw.txPacket()
        k += 1
        next_cycle += period_s
        delay = next_cycle - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            next_cycle = time.monotonic()
    for i in IDS:
        timed("setup", ph.write1ByteTxRx, port, i, 64, 0)
    port.closePort()
    return log


def row(label: str, ms: np.ndarray) -> str:
    finite = np.where(np.isfinite(ms), ms, TIMEOUT_MS * 10)  # a timeout sorts after every answer
    return (
        f"{label:26s} n={len(ms):6d}  median {np.median(finite):6.2f} ms  p99 {np.percentile(finite, 99):7.2f} ms"
        f"  max {f'{ms.max():7.2f} ms' if np.isfinite(ms).all() else ' timeout'}"
        f"  >2 ms {np.mean(ms > 2.0) * 100:5.1f} %  >34 ms {np.mean(ms > TIMEOUT_MS) * 100:5.1f} %"
    )


def rig_baud(rig: str, arm: str) -> int:
    """The baud the emulated servos use without --baud: the shipped config's, else a built-in bus's."""
    path = ROOT / "configs" / f"{rig}.toml"
    if not path.is_file():
        return 57600
    from agents.config import load_rig

    return load_rig(str(path)).arm(arm).bus.baud_rate_bps


def run_once(args: argparse.Namespace, hogs: int, floor: bool) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        link, trace = os.path.join(tmp, "bus"), os.path.join(tmp, "trace.json")
        cmd = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--serve",
            link,
            "--trace",
            trace,
            "--rig",
            args.rig,
            "--arm",
            args.arm,
        ]
        if floor:
            cmd.append("--floor")
        if args.baud:
            cmd += ["--baud", str(args.baud)]
        if args.edge_hz:
            cmd += ["--edge-hz", str(args.edge_hz)]
        if args.nice is not None:
            cmd += ["--nice", str(args.nice)]
        served = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
        procs: list[subprocess.Popen] = []
        try:
            assert served.stdout is not None
            path = served.stdout.readline().strip()
            if not path:
                raise SystemExit("the served bus did not start")
            procs = start_hogs(hogs, args.stress_ng)
            time.sleep(1.0 if hogs else 0.2)  # let the hogs and the emulator settle
            load0 = os.getloadavg()[0]
            log = drive(
                path, args.baud or rig_baud(args.rig, args.arm), args.seconds, args.period_ms / 1e3, args.client
            )
            load1 = os.getloadavg()[0]
        finally:
            stop_all(procs)
            served.terminate()
            served.wait(timeout=20)
        result = json.loads(Path(trace).read_text())
    hog_label = "no hog" if hogs == 0 else f"{hogs} x {'stress-ng --cpu' if args.stress_ng else 'python busy loop'}"
    what = "floor (bare pty responder, no physics)" if floor else f"emulator {args.rig}/{args.arm}"
    print(
        f"-- {what}, {hog_label}; load average {load0:.2f} before, {load1:.2f} after"
        f"{'; served ' + result['summary'] if result['summary'] else ''}",
        flush=True,
    )
    timed = [(k, t0, t1) for k, t0, t1 in log if k != "setup"]
    print(row("  received (client)", np.array([(t1 - t0) * 1e3 for _, t0, t1 in timed])), flush=True)
    # The answer to an instruction is the last write between its t0 and the moment the SDK held
    # the answer (a late answer to an earlier, timed-out instruction comes before it).
    writes = result["writes"]
    ms = []
    for _, t0, t1 in timed:
        i = bisect.bisect_right(writes, t1) - 1 if math.isfinite(t1) else -1
        ms.append((writes[i] - t0) * 1e3 if i >= 0 and writes[i] >= t0 else math.inf)
    print(row("  written (emulator)", np.array(ms)), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="client time per run (default 10)")
    ap.add_argument(
        "--hog",
        type=int,
        default=os.cpu_count() or 2,
        help="CPU hogs for the loaded run (default: one per core); 0: only the unloaded run",
    )
    ap.add_argument("--stress-ng", action="store_true", help="hogs are `stress-ng --cpu N` instead of Python loops")
    ap.add_argument("--only-loaded", action="store_true", help="skip the run without hogs")
    ap.add_argument("--rig", default="koch")
    ap.add_argument("--arm", default="follower")
    ap.add_argument(
        "--baud", type=int, default=None, help="the servos' and the client's baud (default: the rig's; koch: 1000000)"
    )
    ap.add_argument("--edge-hz", type=float, default=None, help="physics rate (default: the rig's)")
    ap.add_argument("--client", choices=("sdk", "agent"), default="sdk")
    ap.add_argument("--period-ms", type=float, default=2.0, help="client cycle (default 2 ms: 500 Hz); 0: back to back")
    ap.add_argument("--no-floor", action="store_true", help="skip the bare pty responder runs")
    ap.add_argument(
        "--nice",
        type=int,
        default=None,
        help="the served bus's nice value (default: igbt emulate's, agents/sim/priority.py); 0: as "
        "the client and the hogs",
    )
    ap.add_argument(
        "--client-nice",
        type=int,
        default=None,
        help="the client's nice value (default: as started); e.g. -10 to take the client's own "
        "scheduling delay out of the figures and see the emulator's",
    )
    ap.add_argument("--serve", metavar="LINK", help=argparse.SUPPRESS)
    ap.add_argument("--trace", help=argparse.SUPPRESS)
    ap.add_argument("--floor", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.serve:
        from agents.sim.priority import DEFAULT_NICE, claim_cpu

        claim_cpu(DEFAULT_NICE if args.nice is None else args.nice)  # as igbt emulate does
        (serve_floor if args.floor else serve_emulator)(args)
        return
    if args.client_nice is not None:
        os.setpriority(os.PRIO_PROCESS, 0, args.client_nice)
    print(
        f"nice: client {os.getpriority(os.PRIO_PROCESS, 0)}, served bus "
        f"{'default (agents/sim/priority.py)' if args.nice is None else args.nice}, hogs 0",
        flush=True,
    )
    print(
        f"{args.rig}/{args.arm}{f' at {args.baud} bps' if args.baud else ''}"
        f"{f', physics at {args.edge_hz:g} Hz' if args.edge_hz else ''}; client {args.client} at "
        f"{1e3 / args.period_ms if args.period_ms else 0:.0f} Hz (ping + sync read of 6 + sync write of 6); "
        f"{os.cpu_count()} CPUs; {args.seconds:g} s per run",
        flush=True,
    )
    for floor in (False,) if args.no_floor else (False, True):
        if not args.only_loaded:
            run_once(args, 0, floor)
        if args.hog > 0:
            run_once(args, args.hog, floor)


if __name__ == "__main__":
    main()
