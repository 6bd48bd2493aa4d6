"""Issue 13: well-formed but hostile messages. Each test replays a finding of the outside attack
at the level where the fix lives (the decoder, the sender guard, the agent's safety rules);
tests/test_faults_hostile.py replays them against real processes."""

from __future__ import annotations

import time
from collections import Counter

import msgspec
import numpy as np
import pytest

from agents import messages as wire
from agents.agent import CommandSlot
from agents.config import ArmConfig
from agents.dynamixel.config import BusConfig, JointConfig
from agents.safety import GoalShaper


class Carrier:
    """A Zenoh sample's payload as the subscriber callbacks read it."""

    class _P:
        def __init__(self, b: bytes) -> None:
            self.b = b

        def to_bytes(self) -> bytes:
            return self.b

    def __init__(self, payload: bytes) -> None:
        self.payload = self._P(payload)


def command(**over) -> dict:
    now = time.time_ns()
    base = msgspec.to_builtins(
        wire.ArmCommand(
            seq=5,
            stamp_ns=now,
            instance=11,
            arm="follower",
            servo="position",
            goal_position_rad=[0.0],
            goal_current_a=[1.0],
            source_stamp_ns=now,
        )
    )
    base.update(over)
    return base


def state(**over) -> dict:
    base = msgspec.to_builtins(
        wire.ArmState(
            seq=5,
            stamp_ns=time.time_ns(),
            instance=22,
            arm="leader",
            q_rad=[0.1],
            dq_rad_s=[0.0],
            current_a=[0.1],
            hardware_error=[0],
            servo=["position"],
            torque_on=[True],
            goal_position_rad=[0.1],
            goal_current_a=[0.0],
        )
    )
    base.update(over)
    return base


def reason(kind, payload: dict | bytes, n: int = 1) -> str | None:
    raw = payload if isinstance(payload, bytes) else msgspec.msgpack.encode(payload)
    try:
        wire.WireDecoder(kind, n).decode(raw)
    except wire.RejectedMessage as exc:
        return exc.reason
    return None


@pytest.mark.parametrize("servo", [999, -1, 5, "velocity", "pwm", "Position", ""])
def test_a_command_with_a_servo_teleop_does_not_use_is_rejected_at_decode(servo):
    assert reason(wire.ArmCommand, command(servo=servo)) == "invalid"


def test_a_schema_1_command_with_an_operating_mode_is_rejected_at_decode():
    old = {k: v for k, v in command().items() if k != "servo"}
    assert reason(wire.ArmCommand, {**old, "operating_mode": 5}) == "invalid"


@pytest.mark.parametrize("field", ["schema", "seq", "stamp_ns", "instance", "source_stamp_ns", "hold", "arm"])
def test_a_command_missing_any_field_is_rejected(field):
    c = command()
    del c[field]
    assert reason(wire.ArmCommand, c) == "invalid"


@pytest.mark.parametrize("field", ["schema", "instance", "holding", "fault", "rejected", "command_seq"])
def test_a_state_missing_any_field_is_rejected(field):
    s = state()
    del s[field]
    assert reason(wire.ArmState, s) == "invalid"


def test_control_requests_still_leave_their_settings_optional_but_not_the_header():
    hdr = {"schema": wire.SCHEMA_VERSION, "seq": 1, "stamp_ns": time.time_ns(), "instance": 3}
    assert reason(wire.ControlRequest, {**hdr, "mode": "frbt"}, None) is None
    for field in hdr:
        assert reason(wire.ControlRequest, {k: v for k, v in hdr.items() if k != field}, None) == "invalid"


AHEAD = object()
"""A stamp 10 s ahead of the clock when the test runs (not when it is collected)."""


@pytest.mark.parametrize(
    "over, why",
    [
        ({"seq": 2**63}, "invalid"),
        ({"seq": 2**64 - 1}, "invalid"),
        ({"seq": -1}, "invalid"),
        ({"stamp_ns": 0}, "invalid"),
        ({"stamp_ns": 10}, "invalid"),
        ({"stamp_ns": AHEAD}, "future"),
        ({"instance": 0}, "invalid"),
        ({"instance": -5}, "invalid"),
        ({"arm": "follower/*"}, "invalid"),
        ({"arm": ""}, "invalid"),
        ({"arm": "x" * 65}, "invalid"),
        ({"goal_position_rad": [1e7]}, "invalid"),
        ({"goal_current_a": [1e6]}, "invalid"),
        ({"source_stamp_ns": 5}, "invalid"),
        ({"source_stamp_ns": AHEAD}, "invalid"),
    ],
)
def test_out_of_range_command_fields_are_rejected(over, why):
    over = {k: time.time_ns() + 10 * 10**9 if v is AHEAD else v for k, v in over.items()}  # stamped when it runs
    assert reason(wire.ArmCommand, command(**over)) == why


@pytest.mark.parametrize(
    "over",
    [
        {"servo": [2]},
        {"servo": ["pwm"]},
        {"hardware_error": [256]},
        {"hardware_error": [-1]},
        {"command_seq": -2},
        {"latency_ns": -7},
        {"tick_rate_hz": -1.0},
        {"hold_reason": "x" * 5000},
        {"q_rad": [1e9]},
        {"rejected": -1},
        {"bus_errors": -1},
    ],
)
def test_out_of_range_state_fields_are_rejected(over):
    assert reason(wire.ArmState, state(**over)) == "invalid"


def test_a_10_mb_payload_is_refused_by_size_before_it_is_decoded():
    dec = wire.WireDecoder(wire.ArmCommand, 1)
    big = msgspec.msgpack.encode(command(goal_position_rad=[0.0] * 1_300_000))
    assert len(big) > 10_000_000
    t0 = time.perf_counter()
    assert dec.try_decode(big) is None
    elapsed = time.perf_counter() - t0
    assert dec.counts == {"ArmCommand.too_large": 1}
    assert elapsed < 0.5, f"refusing took {elapsed:.3f} s: the payload was decoded"  # decoding takes ~1 s


def _msg(kind, **over):
    return wire.WireDecoder(kind, 1).decode(
        msgspec.msgpack.encode(command(**over) if kind is wire.ArmCommand else state(**over))
    )


def test_a_forged_huge_seq_from_the_real_instance_cannot_lock_the_real_sender_out():
    guard = wire.SenderGuard()
    t = 100.0
    assert guard.check(_msg(wire.ArmState, seq=1), t) == ""
    assert guard.check(_msg(wire.ArmState, seq=wire.SEQ_MAX), t + 0.004) == "seq_jump"
    for k in range(2, 50):  # the real sender goes on, every sample taken
        assert guard.check(_msg(wire.ArmState, seq=k), t + 0.004 * k) == ""


def test_forged_states_from_another_instance_are_refused_while_the_real_one_talks():
    guard = wire.SenderGuard()
    t = 100.0
    for k in range(10):
        assert guard.check(_msg(wire.ArmState, seq=k), t + 0.004 * k) == ""
    # The finding: seq 0, then 2^63-ish, from a forger (a fresh instance).
    assert guard.check(_msg(wire.ArmState, seq=0, instance=999), t + 0.05) == "foreign_instance"
    assert guard.check(_msg(wire.ArmState, seq=wire.SEQ_MAX, instance=999), t + 0.051) == "foreign_instance"
    assert guard.check(_msg(wire.ArmState, seq=10), t + 0.052) == ""
    # A real restart: the old instance went silent for a second.
    assert guard.check(_msg(wire.ArmState, seq=0, instance=777), t + 0.052 + wire.SENDER_SILENCE_S + 0.01) == ""
    # Or its liveliness token went away: the next instance is taken at once.
    guard.release()
    assert guard.check(_msg(wire.ArmState, seq=0, instance=555), t + 2.0) == ""


def test_a_forger_copying_the_real_instance_is_seen_as_a_conflict_and_nothing_is_acted_on():
    guard = wire.SenderGuard()
    t = 100.0
    for i in range(40):  # the forger sends seq k just before the real sender does
        t += 0.004
        k = i + 1
        assert guard.check(_msg(wire.ArmState, seq=k), t) == ""  # the forged one
        assert guard.check(_msg(wire.ArmState, seq=k), t + 0.0001) == "out_of_order"  # the real one
        if i < wire.CONFLICT_REFUSALS - 1:
            assert guard.conflict(t + 0.0001) == ""
    assert "two senders share instance" in guard.conflict(t + 0.001)
    assert guard.conflict(t + wire.CONFLICT_HOLD_S + 0.01) == ""  # it clears once the duplicates stop


def test_the_command_slot_keeps_the_real_coordinator_s_commands_through_forged_huge_seqs():
    counts: Counter = Counter()
    slot = CommandSlot("follower", 1, counts)

    def put(**over) -> None:
        slot.on_sample(Carrier(msgspec.msgpack.encode(command(**over))))

    put(seq=1, goal_position_rad=[0.0])  # the real coordinator
    put(seq=wire.SEQ_MAX, goal_position_rad=[1.5])  # forged: its instance, a huge seq
    put(seq=2**50, instance=4242, goal_position_rad=[1.5])  # forged: another instance
    put(seq=2, goal_position_rad=[0.01])  # the real coordinator goes on
    cmd, why = slot.fresh(1.0)
    assert cmd is not None and cmd.seq == 2 and cmd.goal_position_rad == [0.01], why
    assert counts["ArmCommand.seq_jump"] == 1 and counts["ArmCommand.foreign_instance"] == 1


def _arm(**over) -> ArmConfig:
    joints = (JointConfig(name="j0", dxl_id=1, model="XM430-W350", min_rad=-2.0, max_rad=2.0),)
    return ArmConfig(
        role="follower",
        bus=BusConfig(port="/dev/null", joints=joints),
        rate_hz=250.0,
        max_step_rad=0.05,
        max_speed_rad_s=3.0,
        start_tolerance_rad=0.15,
        ramp_speed_rad_s=0.5,
        max_ramp_rad=1.0,
        **over,
    )


def _cmd(q: float, seq: int = 1, servo="position") -> wire.ArmCommand:
    return wire.ArmCommand(
        seq=seq, stamp_ns=time.time_ns(), arm="follower", servo=servo, goal_position_rad=[q], goal_current_a=[1.0]
    )


def test_a_command_the_shaper_cannot_use_holds_instead_of_raising():
    s = GoalShaper(_arm(), np.array([2.0]))
    g = s.shape(np.array([0.0]), _cmd(0.0, servo=999))  # built past the decoder: the shaper still copes
    assert g.holding and "999" in g.reason


def test_a_forged_stream_cannot_move_the_goal_faster_than_max_speed_nor_make_it_jump():
    arm = _arm()
    s = GoalShaper(arm, np.array([2.0]))
    q = 0.0
    s.shape(np.array([q]), _cmd(q))  # engaged at the present position
    goals = [q]
    for k in range(2, 200):  # then it asks for +1.5 rad, then -1.5 rad, each tick
        g = s.shape(np.array([goals[-1]]), _cmd(1.5 if k % 50 < 25 else -1.5, seq=k))
        goals.append(float(g.goal_position_rad[0]))
    steps = np.abs(np.diff(goals))
    assert steps.max() <= arm.max_speed_rad_s / arm.rate_hz + 1e-12, steps.max()
    assert steps.max() > 0.5 * arm.max_speed_rad_s / arm.rate_hz  # it did move, at the limit


def test_a_ramp_toward_a_target_outside_the_joint_limits_is_refused_and_never_started():
    s = GoalShaper(_arm(), np.array([2.0]))
    for _ in range(5):
        g = s.shape(np.array([1.5]), _cmd(50.0))  # a wound-up leader 50 rad away
        assert g.holding and "ramp refused" in g.reason and "limits" in g.reason
        assert g.goal_position_rad[0] == pytest.approx(1.5)  # held where it is, not ramping


def test_a_ramp_farther_than_max_ramp_rad_is_refused_and_a_nearer_one_ramps():
    s = GoalShaper(_arm(), np.array([2.0]))
    g = s.shape(np.array([-0.5]), _cmd(0.9))  # 1.4 rad away, max_ramp_rad 1.0
    assert g.holding and "max_ramp_rad" in g.reason and g.goal_position_rad[0] == pytest.approx(-0.5)
    g = s.shape(np.array([-0.5]), _cmd(0.3, seq=2))  # 0.8 rad away: ramps at ramp_speed_rad_s
    assert "ramping to the leader" in g.reason
    assert g.goal_position_rad[0] == pytest.approx(-0.5 + 0.5 / 250.0)
