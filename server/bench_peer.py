"""``igbt bench --peer``: LeRobot's way of driving a bus next to ours, on the same emulated bus.

LeRobot's ``DynamixelMotorsBus`` drives a follower with one plain dynamixel-sdk ``GroupSyncRead``
of Present_Position (address 132, 4 bytes per motor) and one ``GroupSyncWrite`` of Goal_Position
(116, 4 bytes) per step. Our agent's bus exchange (agents/dynamixel/bus.py) reads more, Present
Current, Velocity and Position (126..135, with Fast Sync Read when the firmware has it), and
writes Goal Current and Goal Position (102..119). Both run here against one emulated bus
(the arm's motors, its baud, wire timing as the rig config says) in one process each, one after
the other within the same minute, each as fast as it can for the same time; the ratio says how
our bus layer's throughput compares, what it carries being stated beside it.
"""

from __future__ import annotations

import multiprocessing
import time

import msgspec
import numpy as np

from agents.config import RigConfig
from agents.dynamixel.bus import DynamixelBus
from agents.dynamixel.modes import mode_for

ADDR_GOAL_POSITION, ADDR_PRESENT_POSITION, POSITION_BYTES = 116, 132, 4
PEER_READS = "Present_Position (4 bytes per motor, plain Sync Read)"
PEER_WRITES = "Goal_Position (4 bytes per motor)"
OURS_READS = "Present Current, Velocity and Position (10 bytes per motor; Fast Sync Read where the firmware has it)"
OURS_WRITES = "Goal Current and Goal Position (18 bytes per motor, one Sync Write)"


class PeerResult(msgspec.Struct, frozen=True, kw_only=True):
    rig: str
    arm: str
    motors: int
    baud_rate_bps: int
    seconds: float
    peer_hz: float
    peer_p99_us: float
    ours_hz: float
    ours_p99_us: float
    ratio: float
    """Our exchanges per second over the peer's."""
    peer_errors: int
    ours_errors: int


def _serve(rig: RigConfig, arm: str, conn) -> None:
    """Child process: the arm's emulated bus, like real motors outside the drivers' process."""
    import gc

    # A forked child inherits the parent's whole heap (a test process's: hundreds of MB of objects);
    # a full collection walking it would stall the bus for tens of ms. Those objects are never freed
    # here, so they leave the collector's view.
    gc.freeze()
    from agents.sim.serve_arm import build_emulator

    with build_emulator(rig, arm) as emu:
        conn.send(emu.port_path)
        conn.recv()


def _peer_loop(port: str, ids: list[int], baud: int, seconds: float) -> tuple[np.ndarray, int]:
    """LeRobot's step: GroupSyncRead Present_Position, then GroupSyncWrite Goal_Position = what was read."""
    import dynamixel_sdk as sdk

    ph, pk = sdk.PortHandler(port), sdk.PacketHandler(2.0)
    if not ph.openPort() or not ph.setBaudRate(baud):
        raise RuntimeError(f"dynamixel-sdk could not open {port} at {baud} bps")
    try:
        read = sdk.GroupSyncRead(ph, pk, ADDR_PRESENT_POSITION, POSITION_BYTES)
        for i in ids:
            read.addParam(i)
        write = sdk.GroupSyncWrite(ph, pk, ADDR_GOAL_POSITION, POSITION_BYTES)
        errors, durations = 0, []
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            t0 = time.perf_counter_ns()
            if read.txRxPacket() != sdk.COMM_SUCCESS:
                errors += 1
                continue
            write.clearParam()
            for i in ids:
                value = read.getData(i, ADDR_PRESENT_POSITION, POSITION_BYTES)
                write.addParam(i, int(value).to_bytes(4, "little", signed=False))
            if write.txPacket() != sdk.COMM_SUCCESS:
                errors += 1
            durations.append(time.perf_counter_ns() - t0)
        return np.array(durations, dtype=float) / 1e3, errors
    finally:
        ph.closePort()


def _our_loop(rig: RigConfig, arm: str, port: str, seconds: float) -> tuple[np.ndarray, int]:
    """Our agent's exchange: one bus read (current, velocity, position) and one write (current, position)."""
    cfg = msgspec.structs.replace(rig.arm(arm).bus, port=port)
    with DynamixelBus(cfg) as bus:
        # as the agent sets them up: a position servo with a current limit where the motor has one
        bus.set_operating_mode([int(mode_for("position", m.measures_current)) for m in bus.models])
        q = bus.read().q_rad
        limit = np.full(len(cfg.joints), 0.5)
        durations = []
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            t0 = time.perf_counter_ns()
            bus.read()
            bus.write(q_rad=q, current_a=limit)
            durations.append(time.perf_counter_ns() - t0)
        st = bus.stats()
    return np.array(durations, dtype=float) / 1e3, st.timeouts + st.corrupt


def run_peer(rig: RigConfig, arm: str, seconds: float) -> PeerResult:
    """Both loops against one emulated bus of ``arm``, ``seconds`` each, the peer's first."""
    parent, child = multiprocessing.Pipe()
    proc = multiprocessing.get_context("fork").Process(target=_serve, args=(rig, arm, child), daemon=True)
    proc.start()
    try:
        port = parent.recv()
        cfg = rig.arm(arm).bus
        ids = [j.dxl_id for j in cfg.joints]
        peer, peer_err = _peer_loop(port, ids, cfg.baud_rate_bps, seconds)
        ours, ours_err = _our_loop(rig, arm, port, seconds)
    finally:
        parent.send("stop")
        proc.join(10)
        if proc.is_alive():
            proc.kill()

    def hz(d: np.ndarray) -> float:
        return float(len(d) / (d.sum() / 1e6)) if len(d) else 0.0

    return PeerResult(
        rig=rig.name,
        arm=arm,
        motors=len(ids),
        baud_rate_bps=cfg.baud_rate_bps,
        seconds=seconds,
        peer_hz=hz(peer),
        peer_p99_us=float(np.percentile(peer, 99)) if len(peer) else float("nan"),
        ours_hz=hz(ours),
        ours_p99_us=float(np.percentile(ours, 99)) if len(ours) else float("nan"),
        ratio=hz(ours) / hz(peer) if hz(peer) > 0 else float("nan"),
        peer_errors=peer_err,
        ours_errors=ours_err,
    )


def format_peer(r: PeerResult) -> str:
    return (
        f"{r.rig}/{r.arm} ({r.motors} motors, {r.baud_rate_bps} bps), {r.seconds:g} s each on one emulated bus:\n"
        f"  LeRobot's way {r.peer_hz:.0f} exchanges/s (p99 {r.peer_p99_us:.0f} us, {r.peer_errors} errors): "
        f"reads {PEER_READS}, writes {PEER_WRITES}\n"
        f"  ours          {r.ours_hz:.0f} exchanges/s (p99 {r.ours_p99_us:.0f} us, {r.ours_errors} errors): "
        f"reads {OURS_READS}, writes {OURS_WRITES}\n"
        f"  ratio ours / LeRobot's: {r.ratio:.2f}"
    )
