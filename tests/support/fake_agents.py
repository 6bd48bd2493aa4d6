"""Stand-ins for a rig's agents (and, optionally, its coordinator) on a real Zenoh session: ArmStates
of every arm at 200 Hz, for tests of one process (recorder, coordinator) without buses."""

from __future__ import annotations

import threading
import time

from agents import messages as wire


class FakeAgents:
    """Publishes every arm's ArmState (``q(t)`` on every joint) and, with ``status``, a
    CoordinatorStatus of the first pair at 50 Hz. Arms in :attr:`silent` publish nothing; an arm in
    :attr:`faults` reports that text as its latched ``fault``."""

    def __init__(self, session, rig, q=lambda t: 0.3, status: bool = False) -> None:
        self.session, self.rig, self.q, self.status = session, rig, q, status
        self.silent: set[str] = set()
        self.faults: dict[str, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        seq, t0 = 0, time.monotonic()
        while not self._stop.is_set():
            seq += 1
            t = time.monotonic() - t0
            for arm in self.rig.arms:
                if arm in self.silent:
                    continue
                n = self.rig.arm(arm).n_joints
                q = [self.q(t)] * n
                self.session.put(
                    wire.key(self.rig.name, arm, "state"),
                    wire.encode(
                        wire.ArmState(
                            seq=seq,
                            stamp_ns=time.time_ns(),
                            arm=arm,
                            q_rad=q,
                            dq_rad_s=[0.1] * n,
                            current_a=[0.01] * n,
                            hardware_error=[0] * n,
                            servo=["position"] * n,
                            torque_on=[True] * n,
                            goal_position_rad=q,
                            goal_current_a=[0.5] * n,
                            tick_rate_hz=200.0,
                            fault=self.faults.get(arm, ""),
                        )
                    ),
                )
            if self.status and seq % 4 == 0:
                pair = self.rig.pairs[0]
                n = self.rig.arm(pair.follower).n_joints
                ps = wire.PairStatus(
                    name=pair.name,
                    gate_a=[0.02] * n,
                    feedforward_a=[0.0] * n,
                    follower_current_a=[0.01] * n,
                    leader_current_a=[0.01] * n,
                    gated_off=False,
                )
                self.session.put(
                    wire.key(self.rig.name, "coordinator", "status"),
                    wire.encode(
                        wire.CoordinatorStatus(
                            seq=seq,
                            stamp_ns=time.time_ns(),
                            rig=self.rig.name,
                            mode="igbt",
                            feedforward=True,
                            stopped=False,
                            pairs=[ps],
                            rate_hz=200.0,
                            state_age_ms={},
                            latency_ms={},
                            rejected={},
                            alive={},
                            faults=[],
                        )
                    ),
                )
            time.sleep(0.005)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
