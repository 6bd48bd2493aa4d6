"""agents/receiver.py: the one latest-wins receiver of agents, coordinator and UI."""

from __future__ import annotations

import time
from collections import Counter

from agents import messages as wire
from agents.receiver import LatestReceiver


def state(seq: int, instance: int = 7, arm: str = "leader") -> bytes:
    return wire.encode(
        wire.ArmState(
            seq=seq,
            stamp_ns=time.time_ns(),
            instance=instance,
            arm=arm,
            q_rad=[0.1],
            dq_rad_s=[0.0],
            current_a=[0.0],
            hardware_error=[0],
            servo=["position"],
            torque_on=[True],
            goal_position_rad=[0.1],
            goal_current_a=[0.0],
        )
    )


def test_it_keeps_the_newest_message_of_one_sender_and_counts_every_refusal():
    counts: Counter = Counter()
    r = LatestReceiver(wire.ArmState, "leader", 1, counts)
    assert r.msg is None
    assert r.offer(state(1), now=10.0).seq == 1
    assert r.offer(state(3), now=10.01).seq == 3
    assert r.offer(state(2), now=10.02) is None and counts["ArmState.out_of_order"] == 1
    assert r.offer(state(4, arm="follower"), now=10.03) is None and counts["ArmState.wrong_arm"] == 1
    assert r.offer(state(5, instance=8), now=10.04) is None and counts["ArmState.foreign_instance"] == 1
    assert r.offer(b"\x93garbage", now=10.05) is None and sum(counts.values()) == 4
    assert r.msg.seq == 3 and r.t_rx == 10.01


def test_a_new_sender_is_taken_after_silence_or_at_once_once_the_old_one_is_released():
    r = LatestReceiver(wire.ArmState, "leader", 1, Counter())
    r.offer(state(100), now=0.0)
    assert r.offer(state(1, instance=9), now=0.5) is None  # the old one may still talk
    assert r.offer(state(1, instance=9), now=0.5 + wire.SENDER_SILENCE_S) is not None
    r.release()
    assert r.offer(state(1, instance=10), now=0.5 + wire.SENDER_SILENCE_S + 0.01) is not None


def test_twenty_duplicates_in_a_second_are_a_conflict_that_the_receiver_reports():
    r = LatestReceiver(wire.ArmState, "leader", 1, Counter())
    r.offer(state(50), now=0.0)
    for k in range(wire.CONFLICT_REFUSALS):
        r.offer(state(50), now=0.01 * (k + 1))
    assert "two senders share instance" in r.conflict(0.3)
