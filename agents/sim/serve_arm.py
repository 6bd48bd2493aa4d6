"""Serve one arm of a rig config as an emulated bus, with a Zenoh side channel.

The emulated bus appears as a pty (symlinked at ``link``) that the arm's agent
opens through dynamixel-sdk like a real adapter. Over Zenoh the emulator also
takes a virtual operator (``igbt/<rig>/<arm>/sim/operator``: torque per joint,
or a force at a URDF frame) and publishes its ground truth
(``igbt/<rig>/<arm>/sim/world``), which only tests and the UI use; the agent
never sees either. A scripted operator from the config (``sim.operator``)
starts pushing at its ``start_s``.
"""

from __future__ import annotations

import logging
import os
import threading
import time

import msgspec
import numpy as np
import zenoh

from agents import clock_sync, delivery, rig_clock
from agents import messages as wire
from agents.config import RigConfig
from agents.errors import ConfigError, IgbtError
from agents.sim.emulator import Emulator
from agents.sim.from_config import build_emulator
from agents.zenoh_session import ZenohConfig, open_session

logger = logging.getLogger(__name__)


class ServeArmConfig(msgspec.Struct, frozen=True, kw_only=True):
    rig: RigConfig
    arm: str
    link: str
    zenoh: ZenohConfig | None = None
    """None: no side channel (the bus alone)."""
    world_rate_hz: float = 50.0


def contact_force(world: object) -> tuple[list[float], str]:
    """The total force the Cartesian obstacles exert on the arm (base frame, N) and the collision
    frame that carries most of it; ([], "") for a world without such obstacles."""
    per_sphere = getattr(world, "contact_force_n", None)
    if per_sphere is None:
        return [], ""
    rows = np.asarray(per_sphere(), dtype=float).reshape(-1, 3)
    if rows.size == 0:
        return [0.0, 0.0, 0.0], ""
    norms = np.linalg.norm(rows, axis=1)
    frame = getattr(world, "collision_frames", [""] * len(rows))[int(np.argmax(norms))] if norms.max() > 0 else ""
    return rows.sum(axis=0).tolist(), frame


class ArmSideChannel:
    """Operator input in, ground truth out, for one emulated arm."""

    def __init__(self, rig: RigConfig, arm: str, emu: Emulator, session: zenoh.Session) -> None:
        self.rig, self.arm, self.emu = rig, arm, emu
        self.ids = [j.dxl_id for j in rig.arm(arm).bus.joints]
        self.counts: dict = {}
        self._decoder = wire.WireDecoder(wire.SimOperatorInput, len(self.ids))
        self._sub = session.declare_subscriber(wire.key(rig.name, arm, "sim", "operator"), self._on_operator)
        self._fault_decoder = wire.WireDecoder(wire.SimFaultRequest, None, self._decoder.counts)
        self._fault_sub = session.declare_subscriber(wire.key(rig.name, arm, "sim", "fault"), self._on_fault)
        self.faults_applied = 0
        self._pub = delivery.sample_publisher(session, wire.key(rig.name, arm, "sim", "world"))
        self.seq = 0

    def _on_operator(self, sample: zenoh.Sample) -> None:
        msg = self._decoder.try_decode(sample.payload.to_bytes())
        if msg is None or msg.arm != self.arm:
            return
        for dxl_id, tau in zip(self.ids, msg.torque_n_m):
            self.emu.set_external_torque(dxl_id, tau)
        try:
            self.emu.grip(
                self.ids,
                msg.hold_q_rad or None,
                msg.stiffness_n_m_per_rad or None,
                msg.damping_n_m_s_per_rad or None,
                msg.max_torque_n_m or None,
            )
        except IgbtError:  # a world without a hand (a bare bus): count it, keep serving
            if msg.grips:
                self._decoder.counts["SimOperatorInput.no_hand"] += 1
        with self.emu.locked() as world:
            if not hasattr(world, "set_operator_force"):
                return
            if msg.frame:
                try:
                    world.set_operator_force(msg.frame, np.asarray(msg.force_n, dtype=float))
                except Exception:  # noqa: BLE001 - a bad frame name from a client must not kill the bus
                    self._decoder.counts["SimOperatorInput.unknown_frame"] += 1
            elif hasattr(world, "clear_operator_forces"):
                world.clear_operator_forces()

    def _on_fault(self, sample: zenoh.Sample) -> None:
        msg = self._fault_decoder.try_decode(sample.payload.to_bytes())
        if msg is None or msg.arm != self.arm:
            return
        try:  # agents/sim/faults.py maps the name to what it does
            self.emu.faults.apply(msg.fault, None if msg.dxl_id < 0 else msg.dxl_id, msg.count, msg.duration_ms / 1e3)
            self.faults_applied += 1
        except IgbtError:  # an unknown ID from a client must not kill the bus
            self._decoder.counts["SimFaultRequest.bad_target"] += 1

    def publish(self) -> None:
        with self.emu.locked() as world:  # a consistent snapshot of the physics
            q = np.asarray(world.q_rad, dtype=float).tolist()
            dq = np.asarray(world.dq_rad_s, dtype=float).tolist()
            contact = np.asarray(world.contact_torque_n_m(), dtype=float).tolist()
            ext = np.asarray(world.external_torque_n_m, dtype=float)
            hand = getattr(world, "hand", None)
            if hand is not None:
                ext = ext + hand.torque_n_m(world.dq_rad_s)
            ext = ext.tolist()
            t = float(self.emu.time_s)
            force, frame = contact_force(world)
        self._pub.put(
            wire.encode(
                wire.SimWorldState(
                    seq=self.seq,
                    stamp_ns=rig_clock.now_ns(),
                    arm=self.arm,
                    q_rad=q,
                    dq_rad_s=dq,
                    contact_torque_n_m=contact,
                    external_torque_n_m=ext,
                    sim_time_s=t,
                    contact_force_n=force,
                    contact_frame=frame,
                )
            )
        )
        self.seq += 1

    def close(self) -> None:
        self._sub.undeclare()
        self._fault_sub.undeclare()
        self._pub.undeclare()


def serve(config: ServeArmConfig, stop: threading.Event, ready=None, done=None) -> int:
    """Serve until ``stop`` is set; ``ready(link, pty)`` is called once the pty is up,
    ``done(emu)`` once the emulated bus has stopped (its ``stats`` are final)."""
    rig, arm = config.rig, config.arm
    link = os.path.abspath(config.link)
    if os.path.lexists(link) and not os.path.islink(link):
        raise ConfigError(f"--link {link} exists and is not a symlink; choose another path or remove it")
    emu = build_emulator(rig, arm)
    session = channel = clock = None
    op = rig.arm(arm).sim.operator
    pending_operator = bool(op.torque_n_m) and op.start_s > 0
    try:
        emu.start()
        if os.path.lexists(link):
            os.unlink(link)
        os.symlink(emu.port_path, link)
        if config.zenoh is not None:
            session = open_session(config.zenoh)
            clock = clock_sync.start_client(session, rig.name)  # stamps its ground truth in rig time
            channel = ArmSideChannel(rig, arm, emu, session)
        if ready is not None:
            ready(link, emu.port_path)
        t0 = time.monotonic()
        period = 1.0 / config.world_rate_hz
        while not stop.wait(period):
            if emu.last_error is not None:
                logger.error("the emulated bus of %r stopped: %s", arm, emu.last_error)
                return 1
            if pending_operator and time.monotonic() - t0 >= op.start_s:
                for j, tau in zip(rig.arm(arm).bus.joints, op.torque_n_m):
                    emu.set_external_torque(j.dxl_id, tau)
                pending_operator = False
            if channel is not None:
                channel.publish()
        return 0
    finally:
        if channel is not None:
            channel.close()
        if clock is not None:
            clock.close()
        if session is not None:
            session.close()
        emu.stop()
        if os.path.islink(link):
            os.unlink(link)
        if done is not None:
            done(emu)
