"""The wire contract: encoding, decoding and what decoding rejects (agents/messages.py)."""

import math
import time

import msgspec
import pytest

from agents import messages as wire


def header(seq=1):
    """What every message must carry (docs/protocol.md)."""
    return {"schema": wire.SCHEMA_VERSION, "seq": seq, "stamp_ns": time.time_ns(), "instance": 7}


def state(**over):
    base = dict(
        **header(3),
        arm="follower",
        q_rad=[0.1, 0.2],
        dq_rad_s=[0.0, 0.0],
        current_a=[0.5, -0.5],
        hardware_error=[0, 0],
        servo=["position", "position"],
        torque_on=[True, True],
        goal_position_rad=[0.1, 0.2],
        goal_current_a=[1.0, 1.0],
    )
    base.update(over)
    return base


def command(**over):
    base = dict(
        **header(),
        arm="leader",
        servo="position",
        goal_position_rad=[0.0, 0.1],
        goal_current_a=[0.2, 0.3],
        source_stamp_ns=-1,
        hold=False,
    )
    base.update(over)
    return base


def full_state(**over):
    """A state with every field, as an agent sends it."""
    msg = wire.ArmState(**state())
    return {**msgspec.to_builtins(msg), **over}


def raw(d):
    return msgspec.msgpack.encode(d)


def test_roundtrip_is_a_messagepack_map_with_field_names():
    msg = wire.ArmState(**state())
    payload = wire.encode(msg)
    as_map = msgspec.msgpack.decode(payload)
    assert as_map["schema"] == wire.SCHEMA_VERSION and as_map["seq"] == 3 and as_map["q_rad"] == [0.1, 0.2]
    assert wire.WireDecoder(wire.ArmState, 2).decode(payload) == msg


@pytest.mark.parametrize(
    "payload, reason",
    [
        (raw({**full_state(), "extra": 1}), "invalid"),  # unknown field
        (raw({k: v for k, v in full_state().items() if k != "q_rad"}), "invalid"),  # missing field
        (raw(full_state(q_rad=[math.nan, 0.0])), "invalid"),  # non-finite
        (raw(full_state(current_a=[math.inf, 0.0])), "invalid"),
        (raw(full_state(schema=99)), "invalid"),  # another schema
        (raw(full_state(q_rad="no")), "invalid"),  # wrong type
        (raw(full_state(q_rad=[0.0, 0.0, 0.0])), "joint_count"),  # wrong joint count
        (b"\xc1\x00", "malformed"),  # not MessagePack
        (raw(full_state())[:-3], "malformed"),  # truncated
    ],
)
def test_rejections_are_counted_by_reason(payload, reason):
    dec = wire.WireDecoder(wire.ArmState, n_joints=2)
    assert dec.try_decode(payload) is None
    assert dec.counts == {f"ArmState.{reason}": 1}
    with pytest.raises(wire.RejectedMessage) as exc:
        dec.decode(payload)
    assert exc.value.reason == reason


def test_command_lists_must_agree_and_be_finite():
    dec = wire.WireDecoder(wire.ArmCommand, n_joints=2)
    ok = command()
    assert dec.decode(raw(ok)).goal_current_a == [0.2, 0.3]
    assert dec.try_decode(raw({**ok, "goal_current_a": [0.2]})) is None
    assert dec.try_decode(raw({**ok, "goal_position_rad": [0.0, -math.inf]})) is None
    assert sum(dec.counts.values()) == 2


def test_control_request_fields_are_optional_and_mode_is_checked():
    dec = wire.WireDecoder(wire.ControlRequest)
    assert dec.decode(raw({**header(0), "mode": "frbt"})).mode == "frbt"
    assert dec.try_decode(raw({**header(0), "mode": "bilateral"})) is None
    assert dec.try_decode(raw({**header(0), "beta": [0.0]})) is None
    assert dec.try_decode(raw({**header(-1)})) is None


def test_key_expressions():
    assert wire.key("aloha", "left_leader", "state") == "igbt/aloha/left_leader/state"
    with pytest.raises(ValueError, match="free of"):
        wire.key("a/b", "state")
    assert wire.key("rig", "*", "state") == "igbt/rig/*/state"
    with pytest.raises(ValueError):
        wire.key("rig", "a*b")
    with pytest.raises(ValueError):
        wire.key("*", "state")


def test_operator_grip_is_checked_and_optional():
    dec = wire.WireDecoder(wire.SimOperatorInput, n_joints=2)
    push = dict(**header(), arm="leader", torque_n_m=[0.1, 0.0])
    assert not dec.decode(raw(push)).grips  # a plain push, as before
    grip = {
        **push,
        "hold_q_rad": [0.0, 0.5],
        "stiffness_n_m_per_rad": [2.0, 2.0],
        "damping_n_m_s_per_rad": [0.1, 0.1],
        "max_torque_n_m": [0.3, 0.3],
    }
    assert dec.decode(raw(grip)).grips
    assert dec.decode(raw({**push, "damping_n_m_s_per_rad": [0.2, 0.0]})).grips  # damping alone
    bad = [
        {**grip, "stiffness_n_m_per_rad": [-1.0, 2.0]},  # negative
        {**grip, "damping_n_m_s_per_rad": [math.nan, 0.1]},  # not finite
        {**grip, "hold_q_rad": [0.0]},  # wrong joint count
        {**push, "stiffness_n_m_per_rad": [2.0, 2.0]},  # a spring without a pose
    ]
    for payload in bad:
        assert dec.try_decode(raw(payload)) is None, payload
    assert dec.counts == {"SimOperatorInput.invalid": 3, "SimOperatorInput.joint_count": 1}
