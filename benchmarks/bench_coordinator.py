"""The coordinator's CPU per state -> command, in one process (issue 17 part 2: goal 50 µs).

A :class:`server.coordinator.Coordinator` on a real Zenoh peer session (nothing else connected,
so ``put`` has no subscriber to deliver to) gets fresh leader and follower states, alternately,
straight into its subscriber callback: each one decodes, checks and takes the state, runs the
law (IGBT, with gravity feedforward on rigs with a follower URDF) and publishes the other arm's
command. Building and encoding the states is timed apart and subtracted. Figures are
``process_time`` per state over blocks of ``--states`` states; printed: the least and the median
over ``--repeats`` blocks. What a Zenoh subscriber thread adds (the callback's entry, the
payload's copy) is not in it; ``igbt bench`` counts the whole process.

Usage:
    .venv/bin/python benchmarks/bench_coordinator.py [--rig koch --rig xm430_pair] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

from agents import messages as wire
from agents import rig_clock
from agents.config import load_rig
from agents.resources import shipped_config
from agents.zenoh_session import ZenohConfig, open_session
from server.coordinator import Coordinator


class _Sample:
    """What the coordinator's state callback reads of a Zenoh sample."""

    class _Payload:
        def __init__(self, data: bytes) -> None:
            self.data = data

        def to_bytes(self) -> bytes:
            return self.data

    def __init__(self, data: bytes) -> None:
        self.payload = self._Payload(data)


def _states(arms: list[str], n: int, seq0: int, count: int):
    """``count`` fresh state samples per arm, alternating, stamped as they are made."""
    for i in range(count):
        for k, arm in enumerate(arms):
            yield (
                arm,
                _Sample(
                    wire.encode(
                        wire.ArmState(
                            seq=seq0 + i,
                            stamp_ns=rig_clock.now_ns(),
                            instance=k + 1,
                            arm=arm,
                            q_rad=[0.1] * n,
                            dq_rad_s=[0.0] * n,
                            current_a=[0.05] * n,
                            hardware_error=[0] * n,
                            servo=["position"] * n,
                            torque_on=[True] * n,
                            goal_position_rad=[0.1] * n,
                            goal_current_a=[0.1] * n,
                        )
                    )
                ),
            )


def bench(rig_name: str, count: int, repeats: int) -> tuple[float, float, str]:
    rig = load_rig(shipped_config(rig_name))
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    try:
        coord = Coordinator(rig, session)
        pr = coord.pairs[0]
        for arm in rig.arms:
            coord.alive[arm] = True
        arms = [pr.cfg.leader, pr.cfg.follower]
        for arm, sample in _states(arms, pr.n, 1, 100):  # warm up
            coord._on_state(arm, sample)
        t = time.process_time()
        for _ in _states(arms, pr.n, 1, count):  # not fed: any seq
            pass
        build_s = time.process_time() - t
        per_state, seq = [], 101  # in order after the warm-up: a jump in seq would be refused
        for _ in range(repeats):
            t = time.process_time()
            for arm, sample in _states(arms, pr.n, seq, count):
                coord._on_state(arm, sample)
            per_state.append((time.process_time() - t - build_s) / (2 * count) * 1e6)
            seq += count
        assert not pr.gated_off, f"the pair held ({pr.reason}): the figure would be a hold's"
        return min(per_state), statistics.median(per_state), pr.reason
    finally:
        session.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rig", action="append", help="shipped rig (repeatable; default koch, xm430_pair)")
    p.add_argument("--states", type=int, default=4000, help="states per arm in each block")
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args()
    for name in args.rig or ["koch", "xm430_pair"]:
        least, median, _ = bench(name, args.states, args.repeats)
        print(f"{name}: coordinator CPU per state -> command: least {least:.1f} us, median {median:.1f} us")


if __name__ == "__main__":
    main()
