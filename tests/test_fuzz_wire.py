"""Fuzzing the wire decoding (agents/messages.py ``WireDecoder``) of every message type, and the
receive paths behind it: the agent's ``CommandSlot`` and the coordinator's state and control inputs.

Hypothesis feeds random bytes, truncations, other message types, and valid encodings of real
messages with fields changed (NaN/Inf, wrong types, wrong lengths, unknown and missing fields,
another schema, negative seq, huge ints and lists). Asserted: ``decode`` returns a message or
raises ``RejectedMessage`` (``try_decode`` counts it by reason), never any other exception, and
every accepted message keeps the contract of docs/protocol.md (schema 1, seq >= 0, the joint
count, finite numbers everywhere). ``IGBT_FUZZ_EXAMPLES`` raises the example count.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from datetime import timedelta

import msgspec
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents import messages as wire
from agents.agent import CommandSlot
from agents.config import load_rig, shipped_config

EXAMPLES = int(os.environ.get("IGBT_FUZZ_EXAMPLES", "300"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=timedelta(seconds=2),
    derandomize=EXAMPLES <= 1000,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
N = 2
NOW = time.time_ns()


def _pair_status() -> wire.PairStatus:
    return wire.PairStatus(
        name="pair",
        gate_a=[0.1, 0.2],
        feedforward_a=[0.0, 0.0],
        follower_current_a=[0.1, 0.2],
        leader_current_a=[0.0, 0.1],
        gated_off=False,
    )


SAMPLES: dict[type, wire._Message] = {
    wire.ArmState: wire.ArmState(
        seq=5,
        stamp_ns=NOW,
        arm="leader",
        q_rad=[0.1, -0.2],
        dq_rad_s=[0.0, 0.0],
        current_a=[0.01, 0.02],
        hardware_error=[0, 0],
        servo=["position", "position"],
        torque_on=[True, True],
        goal_position_rad=[0.1, -0.2],
        goal_current_a=[0.5, 0.5],
        command_seq=3,
        tick_rate_hz=250.0,
        latency_ns=2_000_000,
        clock_offset_ns=-5_000_000_000,
        clock_rtt_ns=400_000,
    ),
    wire.ArmCommand: wire.ArmCommand(
        seq=7,
        stamp_ns=NOW,
        arm="leader",
        servo="position",
        goal_position_rad=[0.1, 0.2],
        goal_current_a=[0.3, 0.4],
        source_stamp_ns=NOW,
    ),
    wire.ControlRequest: wire.ControlRequest(
        seq=1,
        stamp_ns=NOW,
        mode="igbt",
        pair="pair",
        alpha=[1.0, 1.0],
        beta=[1.0, 1.0],
        feedforward=True,
        stop=False,
        torque={"leader": True},
        recover=["leader"],
    ),
    wire.ControlSettings: wire.ControlSettings(
        seq=1,
        stamp_ns=NOW,
        rig="r",
        mode="igbt",
        feedforward=True,
        stopped=False,
        pairs=[wire.PairSettings(name="pair", leader="leader", follower="follower", alpha=[1.0, 1.0], beta=[1.0, 1.0])],
    ),
    wire.CoordinatorStatus: wire.CoordinatorStatus(
        seq=1,
        stamp_ns=NOW,
        rig="r",
        mode="igbt",
        feedforward=True,
        stopped=False,
        pairs=[_pair_status()],
        rate_hz=250.0,
        state_age_ms={"leader": 1.0},
        latency_ms={"leader": 2.0},
        rejected={"ArmState.invalid": 1},
        alive={"leader": True},
        faults=[],
        clock_offset_ms={"coordinator": 0.0, "leader": -5000.0},
        clock_rtt_ms={"leader": 0.4},
    ),
    wire.ClockRequest: wire.ClockRequest(seq=1, stamp_ns=NOW, origin_ns=12345),
    wire.ClockReply: wire.ClockReply(seq=1, stamp_ns=NOW + 10, receive_ns=NOW, transmit_ns=NOW + 10, origin_ns=12345),
    wire.PolicyAction: wire.PolicyAction(
        seq=1, stamp_ns=NOW, arm="follower", goal_position_rad=[0.1, -0.2], rate_hz=30.0
    ),
    wire.SimOperatorInput: wire.SimOperatorInput(seq=1, stamp_ns=NOW, arm="leader", torque_n_m=[0.1, 0.0]),
    wire.SimFaultRequest: wire.SimFaultRequest(
        seq=1, stamp_ns=NOW, arm="leader", fault="freeze", dxl_id=1, duration_ms=20.0
    ),
    wire.SimWorldState: wire.SimWorldState(
        seq=1,
        stamp_ns=NOW,
        arm="leader",
        q_rad=[0.0, 0.1],
        dq_rad_s=[0.0, 0.0],
        contact_torque_n_m=[0.0, 0.0],
        external_torque_n_m=[0.0, 0.0],
        sim_time_s=1.5,
    ),
    wire.RecorderControl: wire.RecorderControl(seq=1, stamp_ns=NOW, action="record", notes="x"),
    wire.RecorderStatus: wire.RecorderStatus(
        seq=1,
        stamp_ns=NOW,
        rig="r",
        dataset="/tmp/d",
        task="t",
        phase="recording",
        episode_index=0,
        episodes_saved=0,
        episodes_total=0,
        episodes_target=0,
        elapsed_s=1.0,
        phase_time_s=10.0,
        frames=30,
        fps=30.0,
    ),
}
KINDS = sorted(SAMPLES, key=lambda k: k.__name__)


def test_every_message_type_has_a_sample() -> None:
    """A new message type in agents/messages.py must be added to SAMPLES (and so be fuzzed)."""
    defined = {
        v
        for v in vars(wire).values()
        if isinstance(v, type) and issubclass(v, wire._Message) and v is not wire._Message
    }
    assert defined == set(SAMPLES)


def _floats(value) -> list[float]:
    if isinstance(value, float):
        return [value]
    if isinstance(value, dict):
        return [f for v in value.values() for f in _floats(v)]
    if isinstance(value, (list, tuple)):
        return [f for v in value for f in _floats(v)]
    return []


def check_contract(msg: wire._Message, kind: type, n_joints: int | None) -> None:
    assert isinstance(msg, kind)  # the strict wire subclass of kind (agents/messages.py)
    assert msg.schema == wire.SCHEMA_VERSION and msg.seq >= 0
    assert all(math.isfinite(f) for f in _floats(msgspec.to_builtins(msg))), msg
    if n_joints is not None and hasattr(msg, "joint_fields"):
        assert all(len(v) == n_joints for v in msg.joint_fields().values())


def decode_checked(kind: type[wire._Message], payload: bytes, n_joints: int | None = N) -> wire._Message | None:
    dec = wire.WireDecoder(kind, n_joints)
    try:
        msg = dec.decode(payload)
    except wire.RejectedMessage as exc:
        assert exc.reason in ("invalid", "malformed", "joint_count", "too_large", "future")
        assert dec.try_decode(payload) is None and sum(dec.counts.values()) == 1
        assert all(k.startswith(f"{kind.__name__}.") for k in dec.counts)
        return None
    check_contract(msg, kind, n_joints)
    return msg


# ---- strategies ----------------------------------------------------------------------------------
odd_values = st.one_of(
    st.sampled_from(
        [
            math.nan,
            math.inf,
            -math.inf,
            -0.0,
            1e308,
            -1e308,
            5e-324,
            2**63,
            -(2**63) - 1,
            2**64,
            -1,
            0,
            None,
            True,
            "",
            "x" * 300,
            b"\x00\xff",
            [],
            {},
            [math.nan],
            [math.inf, 0.0],
            {"a": math.nan},
            [[1.0]],
            ["a", "b"],
            [1, 2, 3],
        ]
    ),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**70), 2**70),
    st.text(max_size=20),
    st.lists(st.floats(allow_nan=True, allow_infinity=True), max_size=6),
    st.lists(st.integers(-(2**65), 2**65), max_size=6),
    st.integers(0, 20_000).map(lambda n: [0.0] * n),
    st.dictionaries(st.text(max_size=5), st.floats(allow_nan=True), max_size=3),
)


def one_joint(raw: dict) -> dict:
    """``raw`` with every two-joint list cut to one joint (the xm430_pair rig)."""
    return {k: v[:1] if isinstance(v, list) and len(v) == N else v for k, v in raw.items()}


@st.composite
def mutated_maps(draw, kinds=KINDS, base=None) -> tuple[type, bytes]:
    kind = draw(st.sampled_from(kinds))
    raw = msgspec.to_builtins(SAMPLES[kind])
    if base is not None:
        raw = base(raw)
    for _ in range(draw(st.integers(1, 3))):
        op = draw(st.sampled_from(("set", "set", "set", "drop", "add", "schema", "seq", "resize", "nested")))
        keys = sorted(raw)
        if op == "set" and keys:
            raw[draw(st.sampled_from(keys))] = draw(odd_values)
        elif op == "drop" and keys:
            raw.pop(draw(st.sampled_from(keys)))
        elif op == "add":
            raw[draw(st.text(min_size=1, max_size=12))] = draw(odd_values)
        elif op == "schema":
            raw["schema"] = draw(st.integers(-5, 10))
        elif op == "seq":
            raw["seq"] = draw(st.integers(-(2**64), 2**64))
        elif op == "resize":
            lists = [k for k in keys if isinstance(raw[k], list)]
            if lists:
                k = draw(st.sampled_from(lists))
                raw[k] = (raw[k] * 4)[: draw(st.integers(0, 7))] if raw[k] else [0.0] * draw(st.integers(0, 5))
        elif op == "nested":
            nested = [k for k in keys if isinstance(raw[k], (list, dict)) and raw[k]]
            if nested:
                k = draw(st.sampled_from(nested))
                if isinstance(raw[k], list) and isinstance(raw[k][0], dict):
                    inner = dict(raw[k][0])
                    inner[draw(st.sampled_from(sorted(inner)))] = draw(odd_values)
                    raw[k] = [inner]
                elif isinstance(raw[k], dict):
                    raw[k] = {draw(st.text(max_size=4)): draw(odd_values)}
    try:
        payload = msgspec.msgpack.encode(raw)
    except (OverflowError, TypeError):  # ints beyond 64 bits: msgspec cannot encode them; send a raw one
        payload = b"\x81\xa6schema\xcf" + (2**64 - 1).to_bytes(8, "big")
    return kind, payload


# ---- tests ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS, ids=lambda k: k.__name__)
def test_the_samples_round_trip(kind: type) -> None:
    msg = decode_checked(kind, wire.encode(SAMPLES[kind]))
    assert msg == SAMPLES[kind]


@FUZZ
@given(st.sampled_from(KINDS), st.binary(max_size=300))
def test_random_bytes_are_rejected_or_valid(kind: type, payload: bytes) -> None:
    decode_checked(kind, payload)


@FUZZ
@given(mutated_maps())
def test_mutated_messages_are_rejected_or_valid(case: tuple[type, bytes]) -> None:
    kind, payload = case
    decode_checked(kind, payload)
    decode_checked(kind, payload, None)


@FUZZ
@given(st.sampled_from(KINDS), st.sampled_from(KINDS), st.data())
def test_truncated_and_foreign_encodings(kind: type, other: type, data) -> None:
    payload = wire.encode(SAMPLES[other])
    cut = data.draw(st.integers(0, len(payload)))
    decode_checked(kind, payload[:cut])
    decode_checked(kind, payload + data.draw(st.binary(min_size=1, max_size=8)))
    got = decode_checked(kind, payload)
    assert (got is not None) == (kind is other) or kind is not other


def test_deep_nesting_and_huge_containers_are_rejected() -> None:
    for payload in (
        b"\x91" * 100_000,
        b"\x81\xa1a" * 50_000,
        b"\xdd\xff\xff\xff\xff",
        b"\xdf\xff\xff\xff\xff",
        b"\xdb\xff\xff\xff\xff",
        b"\xc6\xff\xff\xff\xff",
    ):
        for kind in KINDS:
            assert decode_checked(kind, payload) is None


# ---- receive paths -------------------------------------------------------------------------------
class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class Carrier:
    """What a Zenoh subscriber callback receives, as far as the receive paths look at it."""

    def __init__(self, data: bytes) -> None:
        self.payload = _Payload(data)


@st.composite
def commands(draw) -> bytes:
    raw = msgspec.to_builtins(SAMPLES[wire.ArmCommand])
    raw["stamp_ns"] = raw["source_stamp_ns"] = time.time_ns()
    for _ in range(draw(st.integers(0, 2))):
        key = draw(st.sampled_from([*sorted(raw), "extra"]))
        raw[key] = draw(odd_values)
    try:
        return msgspec.msgpack.encode(raw)
    except (OverflowError, TypeError):
        return b"\xc1"


@FUZZ
@given(st.lists(st.one_of(commands(), st.binary(max_size=80)), min_size=1, max_size=6))
def test_malformed_commands_never_reach_the_command_slot(payloads: list[bytes]) -> None:
    counts: Counter = Counter()
    slot = CommandSlot("leader", N, counts)
    accepted = 0
    for p in payloads:
        before = sum(counts.values())
        slot.on_sample(Carrier(p))  # type: ignore[arg-type]  # a stand-in for zenoh.Sample (payload only)
        rejected = sum(counts.values()) > before
        cmd, _ = slot.fresh(1e9)
        if not rejected and cmd is not None:
            accepted += 1
    cmd, _ = slot.fresh(1e9)
    if cmd is not None:
        check_contract(cmd, wire.ArmCommand, N)
        assert cmd.arm == "leader"
    assert sum(counts.values()) + accepted >= 1  # every payload was either taken or counted


@pytest.fixture(scope="module")
def coordinator():
    from agents.zenoh_session import ZenohConfig, open_session
    from server.coordinator import Coordinator

    rig = load_rig(shipped_config("xm430_pair"))
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    coord = Coordinator(rig, session)
    yield coord
    session.close()


@settings(
    max_examples=min(EXAMPLES, 2000),
    deadline=timedelta(seconds=2),
    derandomize=EXAMPLES <= 1000,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large],
)
@given(mutated_maps(kinds=(wire.ArmState, wire.ControlRequest), base=one_joint))
def test_coordinator_inputs_take_only_valid_messages(coordinator, case: tuple[type, bytes]) -> None:
    _, payload = case
    arm = "leader"
    n = coordinator.rig.arm(arm).n_joints
    counted = sum(coordinator.counts.values())
    coordinator._on_state(arm, Carrier(payload))
    coordinator._on_control(Carrier(payload))
    assert (
        sum(coordinator.counts.values()) > counted
        or decode_checked(wire.ArmState, payload, n)
        or decode_checked(wire.ControlRequest, payload, None)
    )  # taken by one input or counted
    for pr in coordinator.pairs:
        for slot in (pr.leader, pr.follower):
            if slot.msg is not None:
                check_contract(slot.msg, wire.ArmState, n)
        assert len(pr.alpha) == pr.n and len(pr.beta) == pr.n
        assert all(math.isfinite(v) for v in (*pr.alpha, *pr.beta)) and all(b != 0 for b in pr.beta)
    assert coordinator.mode.value in ("spbt", "frbt", "igbt")


@pytest.fixture(scope="module")
def side_channel():
    from agents.sim.from_config import build_emulator
    from agents.sim.serve_arm import ArmSideChannel
    from agents.zenoh_session import ZenohConfig, open_session

    rig = load_rig(shipped_config("xm430_pair"))
    emu = build_emulator(rig, "leader", clock="manual")  # not started: the callbacks need no pty
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    ch = ArmSideChannel(rig, "leader", emu, session)
    yield ch
    ch.close()
    session.close()


@st.composite
def side_channel_inputs(draw) -> bytes:
    kind = draw(st.sampled_from((wire.SimFaultRequest, wire.SimOperatorInput)))
    raw = one_joint(msgspec.to_builtins(SAMPLES[kind]))
    raw["arm"] = "leader"
    if kind is wire.SimFaultRequest:
        raw["fault"] = draw(
            st.sampled_from(
                [
                    "drop",
                    "corrupt",
                    "unplug",
                    "replug",
                    "power_cycle",
                    "overload",
                    "overheat",
                    "electrical_shock",
                    "freeze",
                    "unfreeze",
                    "melt",
                ]
            )
        )
        raw["dxl_id"] = draw(st.sampled_from((-1, 0, 1, 2, 252, 253, 2**40)))
        raw["count"] = draw(st.sampled_from((0, 1, 3, 100_000, 100_001)))
        raw["duration_ms"] = draw(st.sampled_from((0.0, 1.0, 50.0, -1.0, 1e9, math.nan)))
    else:
        raw["frame"] = draw(st.sampled_from(("", "link1", "no_such_frame", "\x00")))
        raw["torque_n_m"] = draw(st.sampled_from(([0.1], [1e308], [math.inf], [], [0.0, 0.0])))
    if draw(st.booleans()):
        raw[draw(st.sampled_from(sorted(raw)))] = draw(odd_values)
    try:
        return msgspec.msgpack.encode(raw)
    except (OverflowError, TypeError):
        return b"\xc1"


@settings(
    max_examples=min(EXAMPLES, 2000),
    deadline=timedelta(seconds=2),
    derandomize=EXAMPLES <= 1000,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(side_channel_inputs())
def test_the_emulators_side_channel_takes_any_payload(side_channel, payload: bytes) -> None:
    """sim/fault and sim/operator callbacks: a bad request is counted, never raised into Zenoh."""
    ch = side_channel
    before = (ch.faults_applied, sum(ch._decoder.counts.values()))
    ch._on_fault(Carrier(payload))
    ch._on_operator(Carrier(payload))
    after = (ch.faults_applied, sum(ch._decoder.counts.values()))
    assert after != before or decode_checked(wire.SimOperatorInput, payload, 1) is not None
    ext = ch.emu.world.external_torque_n_m
    assert all(math.isfinite(float(v)) for v in ext)
    ch.emu.faults.frozen.clear()
    ch.emu.faults.unplugged = False


@pytest.mark.parametrize(
    "field,value", [("beta", [5e-324]), ("beta", [1e-4]), ("beta", [1e4]), ("alpha", [1.7e308]), ("alpha", [-1e4])]
)
def test_control_scales_that_overflow_the_law_are_rejected(field: str, value: list[float]) -> None:
    """Regression (found by fuzzing): finite but absurd scales passed: beta 5e-324 made the leader's
    goal y_f / beta infinite (the coordinator then raised building every command), alpha 1e308 made
    the gate infinite (and its status unreadable)."""
    raw = {"schema": wire.SCHEMA_VERSION, "seq": 1, "stamp_ns": NOW, field: value}
    assert decode_checked(wire.ControlRequest, msgspec.msgpack.encode(raw), None) is None


def test_a_senders_own_status_with_an_infinity_does_not_raise_but_is_rejected_on_decode() -> None:
    """Non-finite numbers are refused where messages are decoded, never where a sender builds one
    (the coordinator's status thread must not die on a bad value), so a receiver counts them."""
    status = msgspec.structs.replace(SAMPLES[wire.CoordinatorStatus], rate_hz=math.inf)
    dec = wire.WireDecoder(wire.CoordinatorStatus)
    assert dec.try_decode(wire.encode(status)) is None
    assert dec.counts["CoordinatorStatus.invalid"] == 1
