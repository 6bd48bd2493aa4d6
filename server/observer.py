"""A rig's traffic read over Zenoh by an outside session: latest states, statuses, sim worlds.

Tests and ``igbt netbench`` (server/netbench/rig.py) watch a running rig with it, send it control
requests and push its emulated arms as a virtual operator would.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import msgspec

from agents import messages as wire
from agents.config import RigConfig
from agents.zenoh_session import ZenohConfig, open_session


def pairs_engaged(status: wire.CoordinatorStatus | None) -> bool:
    """The coordinator has published a status and no pair in it is gated off."""
    return status is not None and not any(p.gated_off for p in status.pairs)


class Observer:
    """Latest states, statuses and sim worlds of a rig, read over Zenoh."""

    def __init__(self, rig: RigConfig, endpoint: str) -> None:
        self.rig = rig
        self.session = open_session(ZenohConfig(mode="client", connect=(endpoint,)))
        self.states: dict[str, wire.ArmState] = {}
        self.worlds: dict[str, wire.SimWorldState] = {}
        self.status: wire.CoordinatorStatus | None = None
        self.history: dict[str, list[wire.ArmState]] = {a: [] for a in rig.arms}
        dec_s, dec_w = wire.WireDecoder(wire.ArmState), wire.WireDecoder(wire.SimWorldState)
        dec_c = wire.WireDecoder(wire.CoordinatorStatus)
        self.decoders = (dec_s, dec_w, dec_c)

        def on_state(s):
            m = dec_s.try_decode(s.payload.to_bytes())
            if m is not None:
                self.states[m.arm] = m
                self.history[m.arm].append(m)

        def on_world(s):
            m = dec_w.try_decode(s.payload.to_bytes())
            if m is not None:
                self.worlds[m.arm] = m

        def on_status(s):
            m = dec_c.try_decode(s.payload.to_bytes())
            if m is not None:
                self.status = m

        name = rig.name
        self._subs = [
            self.session.declare_subscriber(wire.key(name, "*", "state"), on_state),
            self.session.declare_subscriber(wire.key(name, "*", "sim", "world"), on_world),
            self.session.declare_subscriber(wire.key(name, "coordinator", "status"), on_status),
        ]
        self._seq = 0

    def control(self, **fields) -> None:
        self._seq += 1
        self.session.put(
            wire.key(self.rig.name, "control"),
            wire.encode(wire.ControlRequest(seq=self._seq, stamp_ns=time.time_ns(), **fields)),
        )

    def settings(self) -> wire.ControlSettings:
        for reply in self.session.get(wire.key(self.rig.name, "control"), timeout=3.0):
            return msgspec.msgpack.decode(reply.ok.payload.to_bytes(), type=wire.ControlSettings)
        raise AssertionError("no reply to the control query")

    def push(
        self,
        arm: str,
        torques: Sequence[float],
        *,
        hold_q_rad: Sequence[float] = (),
        stiffness_n_m_per_rad: Sequence[float] = (),
        damping_n_m_s_per_rad: Sequence[float] = (),
        max_torque_n_m: Sequence[float] = (),
    ) -> None:
        """The virtual operator's input: constant torques plus an optional grip (empty: none;
        see wire.SimOperatorInput)."""
        self._seq += 1
        self.session.put(
            wire.key(self.rig.name, arm, "sim", "operator"),
            wire.encode(
                wire.SimOperatorInput(
                    seq=self._seq,
                    stamp_ns=time.time_ns(),
                    arm=arm,
                    torque_n_m=list(torques),
                    hold_q_rad=list(hold_q_rad),
                    stiffness_n_m_per_rad=list(stiffness_n_m_per_rad),
                    damping_n_m_s_per_rad=list(damping_n_m_s_per_rad),
                    max_torque_n_m=list(max_torque_n_m),
                )
            ),
        )

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()
