"""The wire contract: every message that crosses Zenoh, and how it is checked.

This module owns the wire messages; nothing else defines one. Each message is
a msgspec Struct encoded as a MessagePack map with a schema version
(``schema``), a per-sender sequence number (``seq``) and a timestamp
(``stamp_ns``, rig time: the coordinator's clock as the sender estimates it,
agents/rig_clock.py). Latest wins: receivers drop
anything whose ``seq`` is not newer than the last they accepted.

Decoding rejects unknown fields, missing fields, wrong types, another schema
version, wrong joint counts and non-finite numbers. :class:`WireDecoder`
counts each rejection by reason so the coordinator can publish the counts.
Key expressions are built by :func:`key` from the rig name (docs/protocol.md).
"""

from __future__ import annotations

import functools
import itertools
import math
import secrets
from collections import Counter, deque
from typing import Annotated, ClassVar, Generic, Literal, TypeVar, cast

import msgspec

from agents import rig_clock

SCHEMA_VERSION = 2
"""2: commands and states name the servo intent (``servo``), not Operating Mode register values."""
SCALE_MIN, SCALE_MAX = 1e-3, 1e3
"""Bounds of alpha (|alpha| <= max) and beta (min <= |beta| <= max), on the wire and in rig configs."""

# -- ranges every decoded message is checked against (docs/protocol.md, "Ranges") ----------------
MAX_JOINTS = 64
"""Longest per-joint list a message may carry."""
SEQ_MAX = 2**53
"""Largest ``seq`` (exact in a double, so any client can count it)."""
STAMP_MIN_NS = 1_500_000_000 * 10**9
"""Earliest ``stamp_ns`` taken (2017-07-14): a zero or tiny stamp is a bug or a forgery."""
STAMP_MAX_NS = 2**63 - 1
FUTURE_TOLERANCE_NS = 500_000_000
"""A message stamped more than this ahead of the receiver's clock is rejected (``.future``)."""
MAX_PAYLOAD_BYTES = 16 * 1024
"""Largest payload decoded (a 64-joint ArmState with long texts is ~6 KiB); status messages may
be larger (:data:`MAX_STATUS_PAYLOAD_BYTES`)."""
MAX_STATUS_PAYLOAD_BYTES = 256 * 1024
SEQ_SLACK = 1000
"""How far ``seq`` may run ahead of the time since the sender's last accepted message at
:data:`SEQ_RATE_MAX_HZ`: a forged jump (``seq`` 2^53) cannot lock the real sender out."""
SEQ_RATE_MAX_HZ = 100_000.0
CONFLICT_REFUSALS = 20
CONFLICT_WINDOW_S = 1.0
CONFLICT_HOLD_S = 1.0
"""A key whose current instance has this many duplicates or seq jumps refused within the window
has two senders behind one instance (a forger copying it): receivers act on nothing from it until
this long after the last such refusal."""
SENDER_SILENCE_S = 1.0
"""A message from another sender instance is taken only after this long without an accepted
message from the current one (a restarted agent or coordinator, ``igbt replay --drive``)."""

ModeName = Literal["spbt", "frbt", "igbt"]
DriveSource = Literal["teleop", "policy"]
"""What drives a pair's follower: its leader (teleoperation) or a policy (:class:`PolicyAction`)."""
ServoIntent = Literal["position", "current"]
"""What a command asks of an arm's servos: ``position``, a position servo whose current is limited
to ``goal_current_a`` (SPBT's full limit, IGBT's gate); ``current``, a current servo driven to
``goal_current_a`` (an FRBT leader). The agent picks the Operating Mode that realises it per joint
(agents/dynamixel/modes.py)."""
ServoKind = Literal["position", "current", "velocity"]
"""What a joint's servo is set up as, reported in a state: an intent above, or ``velocity`` (a mode
teleoperation never uses, left by another tool)."""

Name = Annotated[str, msgspec.Meta(pattern=r"^[^/*$?#\s]{1,64}$")]
"""An arm, pair or process name: 1..64 characters, none of / * $ ? # or white space."""
Text = Annotated[str, msgspec.Meta(max_length=4096)]
Seq = Annotated[int, msgspec.Meta(ge=0, le=SEQ_MAX)]
Stamp = Annotated[int, msgspec.Meta(ge=STAMP_MIN_NS, le=STAMP_MAX_NS)]
OptStamp = Annotated[int, msgspec.Meta(ge=-1, le=STAMP_MAX_NS)]
Instance = Annotated[int, msgspec.Meta(ge=1, le=2**63 - 1)]
Count = Annotated[int, msgspec.Meta(ge=0, le=2**63 - 1)]
RAD_MAX = 1e6
"""Joint angles: a leader pushed around freely may wind up far, but never past a million radians."""
AMP_MAX = 1e3
Rad = Annotated[float, msgspec.Meta(ge=-RAD_MAX, le=RAD_MAX)]
RadS = Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)]
Amp = Annotated[float, msgspec.Meta(ge=-AMP_MAX, le=AMP_MAX)]
Joints = Annotated[list[Rad], msgspec.Meta(max_length=MAX_JOINTS)]
JointsS = Annotated[list[RadS], msgspec.Meta(max_length=MAX_JOINTS)]
JointsA = Annotated[list[Amp], msgspec.Meta(max_length=MAX_JOINTS)]
Floats = Annotated[list[float], msgspec.Meta(max_length=MAX_JOINTS)]
HwError = Annotated[int, msgspec.Meta(ge=0, le=255)]
ClockOffset = Annotated[int, msgspec.Meta(ge=-(2**62), le=2**62)]
"""A clock offset in ns: about +-146 years (a machine that booted into 1970 is still in range)."""


def new_instance() -> int:
    """A random sender instance id (1..2^63-1): drawn once per sender when it starts."""
    return secrets.randbits(63) or 1


_PROCESS_INSTANCE = new_instance()


def within(values: list[float], bound: float) -> bool:
    """Every value within ``±bound`` (a NaN is not): what a receiver's decoder takes. A sender checks
    a computed message with it, since building a message checks only that its numbers are finite."""
    return all(-bound <= v <= bound for v in values)


def _check_finite(name: str, values) -> None:
    if not all(map(math.isfinite, values)):  # the loop in C; the slow path only names the culprit
        bad = next(v for v in values if not math.isfinite(v))
        raise ValueError(f"{name} contains a non-finite number ({bad})")


def _check_finite_fields(struct: msgspec.Struct, names: tuple[str, ...]) -> None:
    """Every number in the named list fields of ``struct`` is finite: one pass over all of them
    (made on every decode and every send), the field named only when one is not."""
    if not all(map(math.isfinite, itertools.chain.from_iterable(map(struct.__getattribute__, names)))):
        for name in names:
            _check_finite(name, getattr(struct, name))


def _bounded(t: msgspec.inspect.FloatType) -> bool:
    """Bounds on both sides: msgspec's decoder then refuses NaN and both infinities itself."""
    return (t.ge is not None or t.gt is not None) and (t.le is not None or t.lt is not None)


def _needs_check(t: msgspec.inspect.Type) -> bool:
    """Can a decoded value of this type hold a float that msgspec let through unchecked?"""
    if isinstance(t, msgspec.inspect.FloatType):
        return not _bounded(t)
    if isinstance(t, (msgspec.inspect.ListType, msgspec.inspect.TupleType, msgspec.inspect.VarTupleType)):
        items = t.item_types if isinstance(t, msgspec.inspect.TupleType) else (t.item_type,)
        return any(_needs_check(i) for i in items)
    if isinstance(t, msgspec.inspect.DictType):
        return _needs_check(t.value_type)
    if isinstance(t, msgspec.inspect.UnionType):
        return any(_needs_check(i) for i in t.types)
    if isinstance(t, msgspec.inspect.StructType):
        return any(_needs_check(f.type) for f in t.fields)
    return isinstance(t, msgspec.inspect.AnyType)


@functools.cache
def _unchecked_fields(kind: type) -> tuple[str, ...]:
    """The fields of ``kind`` that :func:`_check_all_finite` must look at (computed once per type)."""
    info = msgspec.inspect.type_info(kind)
    assert isinstance(info, msgspec.inspect.StructType)
    return tuple(f.name for f in info.fields if _needs_check(f.type))


def _check_all_finite(struct: msgspec.Struct, where: str = "") -> None:
    """Every float in ``struct`` (in lists, dict values and nested structs too) is finite.

    Fields whose floats all carry bounds on both sides are skipped: the decoder refused
    non-finite values there already (a NaN fails every comparison, an infinity one of them).
    """
    for name in _unchecked_fields(type(struct)):
        v = getattr(struct, name)
        if isinstance(v, float):
            if not math.isfinite(v):
                raise ValueError(f"{where}{name} is not a finite number ({v})")
        elif isinstance(v, msgspec.Struct):
            _check_all_finite(v, f"{where}{name}.")
        elif isinstance(v, list) and v:
            if isinstance(v[0], msgspec.Struct):
                for i, item in enumerate(v):
                    _check_all_finite(item, f"{where}{name}[{i}].")
            elif isinstance(v[0], float):
                _check_finite(f"{where}{name}", v)
        elif isinstance(v, dict) and v:
            _check_finite(f"{where}{name}", [x for x in v.values() if isinstance(x, float)])


class _Message(msgspec.Struct, kw_only=True, forbid_unknown_fields=True, omit_defaults=False):
    schema: int = SCHEMA_VERSION
    """Schema version; a receiver rejects any other."""
    seq: Seq
    """Sequence number, increasing per sender instance."""
    stamp_ns: Stamp
    """Rig time (:func:`agents.rig_clock.now_ns`, the coordinator's clock) when the message was made."""
    instance: Instance = msgspec.field(default_factory=lambda: _PROCESS_INSTANCE)
    """Random id of the sending instance, drawn when it starts (:func:`new_instance`): a
    restarted sender is a new instance, and ``seq`` counts per instance."""

    wire_required: ClassVar[tuple[str, ...]] = ()
    """Fields besides the header that a decoded message must carry (a class constant, not on the wire)."""
    max_payload_bytes: ClassVar[int] = MAX_PAYLOAD_BYTES
    checks_future: ClassVar[bool] = True
    """Refuse a ``stamp_ns`` ahead of this process's rig clock (not for the clock exchange itself,
    which runs before the clocks agree)."""
    joint_field_names: ClassVar[tuple[str, ...]] = ()
    """The fields with one entry per joint: a receiver that knows the arm checks their length."""

    def __eq__(self, other: object) -> bool:
        """Field by field; a decoded message (of the strict wire subclass) equals the one sent."""
        if not isinstance(other, _Message):
            return NotImplemented
        mine, theirs = type(self), type(other)
        if not (issubclass(mine, theirs) or issubclass(theirs, mine)):
            return False
        return msgspec.structs.astuple(self) == msgspec.structs.astuple(other)

    __hash__ = None  # type: ignore[assignment]  # unhashable on purpose: __eq__ compares fields

    def joint_fields(self) -> dict[str, list]:
        """The per-joint fields by name (:attr:`joint_field_names`)."""
        return {n: getattr(self, n) for n in self.joint_field_names}

    def __post_init__(self) -> None:
        if self.schema != SCHEMA_VERSION:
            raise ValueError(f"schema {self.schema} is not supported (this build speaks {SCHEMA_VERSION})")
        if self.seq < 0:
            raise ValueError(f"seq must be >= 0, got {self.seq}")


_STATE_FLOATS = ("q_rad", "dq_rad_s", "current_a", "goal_position_rad", "goal_current_a")
"""The float lists of :class:`ArmState`."""


class ArmState(_Message):
    """``igbt/<rig>/<arm>/state``: published by an agent every tick."""

    wire_required: ClassVar[tuple[str, ...]] = ("*",)
    joint_field_names: ClassVar[tuple[str, ...]] = (
        "q_rad",
        "dq_rad_s",
        "current_a",
        "hardware_error",
        "servo",
        "torque_on",
        "goal_position_rad",
        "goal_current_a",
    )

    arm: Name
    q_rad: Joints
    """Joint positions after offset and sign."""
    dq_rad_s: JointsS
    current_a: JointsA
    """Present Current; for joints that cannot measure it, an estimate from Present Load."""
    hardware_error: Annotated[list[HwError], msgspec.Meta(max_length=MAX_JOINTS)]
    """Hardware Error Status (register 70) bits per joint; 0 = healthy."""
    servo: Annotated[list[ServoKind], msgspec.Meta(max_length=MAX_JOINTS)]
    """What each joint's servo is set up as (from its Operating Mode, agents/dynamixel/modes.py)."""
    torque_on: Annotated[list[bool], msgspec.Meta(max_length=MAX_JOINTS)]
    goal_position_rad: Joints
    """The goal actually written this tick (after clamping)."""
    goal_current_a: JointsA
    """The goal current / current limit actually written this tick."""
    command_seq: Annotated[int, msgspec.Meta(ge=-1, le=SEQ_MAX)] = -1
    """``seq`` of the command applied this tick (-1: none yet)."""
    holding: bool = False
    """True while the agent ignores commands and holds (deadman, fault, stop, start-up, ramp)."""
    hold_reason: Text = ""
    """Why it holds, e.g. "deadman: no command for 60 ms"; empty when not holding."""
    fault: Text = ""
    """A fault that latches until an operator acts (hardware error, bus lost); empty when healthy."""
    bus_errors: Count = 0
    """Transient bus errors so far (retried within budget)."""
    tick_rate_hz: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] = 0.0
    """Achieved loop rate over the last second."""
    latency_ns: Annotated[int, msgspec.Meta(ge=-1, le=3600 * 10**9)] = -1
    """On a leader: follower bus read to this bus write, from the applied command (-1: unknown)."""
    rejected: Count = 0
    """Messages this agent rejected so far (malformed, out of order, late, wrong arm...)."""
    clock_offset_ns: ClockOffset = 0
    """The agent's rig time minus its machine's wall clock (agents/rig_clock.py; 0 until its first
    clock estimate, or on the coordinator's machine)."""
    clock_rtt_ns: Annotated[int, msgspec.Meta(ge=-1, le=3600 * 10**9)] = -1
    """Round trip of the clock exchange behind that estimate (-1: no estimate yet, the agent stamps
    with its wall clock; 0: it shares the coordinator's process). Half of it bounds the error."""
    sample_link: Text = ""
    """The protocol its session carries samples on, as Zenoh opened the links (agents/link_report.py):
    "udp" when the UDP link beside TCP is up, else e.g. "tcp"."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_finite_fields(self, _STATE_FLOATS)
        if not math.isfinite(self.tick_rate_hz):
            raise ValueError(f"tick_rate_hz is not a finite number ({self.tick_rate_hz})")

    @property
    def n_joints(self) -> int:
        return len(self.q_rad)


class ArmCommand(_Message):
    """``igbt/<rig>/<arm>/command``: published by the coordinator for one arm."""

    wire_required: ClassVar[tuple[str, ...]] = ("*",)
    joint_field_names: ClassVar[tuple[str, ...]] = ("goal_position_rad", "goal_current_a")

    arm: Name
    servo: ServoIntent
    """What the arm's servos must be: ``position`` (current-limited) or ``current``."""
    goal_position_rad: Joints
    goal_current_a: JointsA
    """``current``: the current to apply. ``position``: the current limit (the IGBT gate)."""
    source_stamp_ns: OptStamp = -1
    """``stamp_ns`` of the peer's state this command was computed from (for latency)."""
    hold: bool = False
    """Stop button / fault: hold position (follower) or close the gate (leader)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_finite_fields(self, self.joint_field_names)
        if len(self.goal_position_rad) != len(self.goal_current_a):
            raise ValueError(
                f"goal_position_rad has {len(self.goal_position_rad)} joints but "
                f"goal_current_a has {len(self.goal_current_a)}"
            )

    @property
    def n_joints(self) -> int:
        return len(self.goal_position_rad)


class ControlRequest(_Message):
    """``igbt/<rig>/control`` put: change settings live. Absent fields stay as they are."""

    mode: ModeName | None = None
    pair: Name | None = None
    """Pair to change (its name); None: every pair. Only alpha/beta are per pair."""
    alpha: Floats | None = None
    beta: Floats | None = None
    feedforward: bool | None = None
    stop: bool | None = None
    """True: every arm into its safe hold; False: release the stop."""
    torque: Annotated[dict[Name, bool], msgspec.Meta(max_length=MAX_JOINTS)] | None = None
    """Per arm name: torque on (True) or off (False)."""
    recover: Annotated[list[Name], msgspec.Meta(max_length=MAX_JOINTS)] | None = None
    """Arms to recover from a latched fault: reboot the motors with a hardware error (or wait for a
    lost bus to answer again), Goal Position = Present Position, torque on. Never automatic."""
    source: DriveSource | None = None
    """What drives the follower of ``pair`` (None: every pair): ``teleop`` (its leader, under the
    law in force) or ``policy`` (:class:`PolicyAction` on ``igbt/<rig>/<follower>/policy``, the
    leader mirroring the follower with a low current limit)."""
    takeover: bool | None = None
    """True: the operator takes over the policy-driven follower of ``pair`` (a UI button or key):
    teleop under the law in force, the follower's goal ramped to the leader's, marked as an
    intervention until a hand-back (``source = "policy"``). False: nothing."""
    takeover_current_a: Floats | None = None
    """Per joint of ``pair``'s leader: a leader current above this (A) for 0.1 s while the policy
    drives takes over as :attr:`takeover` does (the operator moves the leader against the policy);
    0 turns a joint's detection off."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("alpha", "beta", "takeover_current_a"):
            v = getattr(self, name)
            if v is not None:
                _check_finite(name, v)
        if self.takeover_current_a is not None and any(not 0.0 <= a <= 1e3 for a in self.takeover_current_a):
            raise ValueError("takeover_current_a must be within 0..1000 A per joint")
        if self.beta is not None and any(b == 0 for b in self.beta):
            raise ValueError("beta must be non-zero per joint")
        # finite is not enough: beta 5e-324 made y_f / beta infinite, alpha 1e308 an infinite gate
        if self.alpha is not None and any(abs(a) > SCALE_MAX for a in self.alpha):
            raise ValueError(f"alpha must be within +-{SCALE_MAX:g} per joint")
        if self.beta is not None and any(not SCALE_MIN <= abs(b) <= SCALE_MAX for b in self.beta):
            raise ValueError(f"|beta| must be within {SCALE_MIN:g}..{SCALE_MAX:g} per joint")


class PairSettings(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    name: Name
    leader: Name
    follower: Name
    alpha: Floats
    beta: Floats
    source: DriveSource = "teleop"
    """What drives the follower: ``teleop`` or ``policy``."""


class ControlSettings(_Message):
    """Reply to a query on ``igbt/<rig>/control``: the settings in force."""

    max_payload_bytes: ClassVar[int] = MAX_STATUS_PAYLOAD_BYTES

    rig: Name
    mode: ModeName
    feedforward: bool
    stopped: bool
    pairs: Annotated[list[PairSettings], msgspec.Meta(max_length=MAX_JOINTS)]


class PairStatus(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    name: Name
    gate_a: Floats
    """Current IGBT gate ``|alpha (i_f - i_ff)|`` per joint (0 when closed)."""
    feedforward_a: Floats
    """Gravity feedforward ``i_ff`` per joint."""
    follower_current_a: Floats
    leader_current_a: Floats
    gated_off: bool
    """True while the pair's gate is forced shut (stale state, fault, stop)."""
    reason: Text = ""
    source: DriveSource = "teleop"
    """What drives the follower: ``teleop`` (its leader) or ``policy`` (:class:`PolicyAction`)."""
    policy: Text = ""
    """In ``policy`` source: what the policy input does ("tracking at 30 Hz", "ramping to the first
    target", "deadman: no policy action for 260 ms"...); empty in ``teleop``."""
    intervention: bool = False
    """True while the operator has taken over from the policy (``source`` is then ``teleop``),
    until the hand-back."""
    takeover: Text = ""
    """While ``intervention``: how the operator took over (the leader's current, a request)."""
    policy_action_rad: Floats = msgspec.field(default_factory=list)
    """The policy's newest target per joint (also during an intervention, when it drives nothing);
    empty before its first."""


class LinkStatus(msgspec.Struct, kw_only=True, forbid_unknown_fields=True, omit_defaults=True):
    """How one process's link to the rig looks (``CoordinatorStatus.links``)."""

    samples: Text = ""
    """The protocol its states / commands travel on ("udp" beside TCP, "tcp", "tls", ...; "" unknown)."""
    requests: Text = ""
    """The protocol its reliable traffic travels on."""
    rtt_ms: Annotated[float, msgspec.Meta(ge=-1.0, le=3.6e6)] = -1.0
    """Round trip of its clock exchange with the coordinator (-1: none yet; 0: the coordinator)."""
    clock_offset_ms: Annotated[float, msgspec.Meta(ge=-4.6e12, le=4.6e12)] = 0.0
    """Rig time minus that machine's wall clock."""
    loss: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0
    """Share of its states that did not reach the coordinator over the last 2 s (gaps in ``seq``)."""
    holds_per_min: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] = 0.0
    """Times its agent began to hold, per minute, over the last minute."""


class CoordinatorStatus(_Message):
    """``igbt/<rig>/coordinator/status``: at least 50 Hz."""

    max_payload_bytes: ClassVar[int] = MAX_STATUS_PAYLOAD_BYTES

    rig: Name
    mode: ModeName
    feedforward: bool
    stopped: bool
    pairs: Annotated[list[PairStatus], msgspec.Meta(max_length=MAX_JOINTS)]
    rate_hz: float
    """Achieved command rate over the last second."""
    state_age_ms: Annotated[dict[Name, float], msgspec.Meta(max_length=1024)]
    """Per arm: age of the newest state (since it arrived, or since its stamp if older: what ``stale_ms`` judges)."""
    latency_ms: Annotated[dict[Name, float], msgspec.Meta(max_length=1024)]
    """Per arm: latest reported latency (leader: follower read to leader write)."""
    rejected: Annotated[dict[Text, Count], msgspec.Meta(max_length=1024)]
    """Rejected messages by reason, all keys together."""
    alive: Annotated[dict[Name, bool], msgspec.Meta(max_length=1024)]
    """Per process name: liveliness token present."""
    faults: Annotated[list[Text], msgspec.Meta(max_length=1024)]
    clock_offset_ms: Annotated[dict[Name, float], msgspec.Meta(max_length=1024)] = msgspec.field(default_factory=dict)
    """Per process (each arm, and ``coordinator``): rig time minus that machine's wall clock, as
    the process reported it (the coordinator's own: 0 unless its wall clock stepped since it started)."""
    clock_rtt_ms: Annotated[dict[Name, float], msgspec.Meta(max_length=1024)] = msgspec.field(default_factory=dict)
    """Per arm: round trip of its clock exchange with the coordinator (-1: not synced yet)."""
    links: Annotated[dict[Name, LinkStatus], msgspec.Meta(max_length=1024)] = msgspec.field(default_factory=dict)
    """Per arm, and ``coordinator``: which link carries what, round trip, clock offset, loss, holds."""
    delay_ms: Annotated[dict[Name, float], msgspec.Meta(max_length=1024)] = msgspec.field(default_factory=dict)
    """Per pair: the one-way network delay between its arms the coordinator measured (half the
    two arms' round trips to it; 0 below ``delay_compensation_min_ms``)."""
    warnings: Annotated[list[Text], msgspec.Meta(max_length=1024)] = msgspec.field(default_factory=list)
    """What the operator should know about the link: a delay outside the law's safe envelope, a
    deadman shorter than the commands' way across the network."""


class ClockRequest(_Message):
    """Query payload on ``igbt/<rig>/clock`` (the coordinator answers with a :class:`ClockReply`).

    A query may also carry no payload. Its ``stamp_ns`` is the asker's rig clock, which may be far
    off before the first exchange: it is not checked against the coordinator's clock.
    """

    checks_future: ClassVar[bool] = False

    origin_ns: Annotated[int, msgspec.Meta(ge=0, le=STAMP_MAX_NS)] = 0
    """Any number of the asker's (its send time on its own clock): echoed in the reply."""


class ClockReply(_Message):
    """Reply on ``igbt/<rig>/clock``: the coordinator's reference time, NTP style (agents/clock_sync.py).

    ``instance`` is the coordinator's; a new one means a new timebase. ``stamp_ns`` equals
    ``transmit_ns``; neither is checked against the receiver's clock, which this reply sets.
    """

    wire_required: ClassVar[tuple[str, ...]] = ("*",)
    checks_future: ClassVar[bool] = False

    receive_ns: Stamp
    """Rig time when the coordinator received the query."""
    transmit_ns: Stamp
    """Rig time when it sent this reply."""
    origin_ns: Annotated[int, msgspec.Meta(ge=0, le=STAMP_MAX_NS)] = 0
    """The query's ``ClockRequest.origin_ns`` (0: the query carried none)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.transmit_ns < self.receive_ns:
            raise ValueError(f"transmit_ns {self.transmit_ns} is before receive_ns {self.receive_ns}")


class SimOperatorInput(_Message):
    """``igbt/<rig>/<arm>/sim/operator``: a virtual operator's push on an emulated arm.

    Only emulated buses listen to it; it replaces the previous input (an input without a
    grip lets go). The grip is a hand's impedance that the emulator evaluates in every
    physics step (agents/sim/hand.py): ``clip(K (hold - q), +-max) - D dq`` per joint, so a
    script can hold and damp a joint without sampling it over the network.
    """

    arm: Name
    torque_n_m: Floats
    """External torque per joint."""
    frame: Text = ""
    """Optional frame of the arm's URDF where ``force_n`` acts (through the Jacobian transpose)."""
    force_n: Floats = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    hold_q_rad: Floats = msgspec.field(default_factory=list)
    """The grip: pose the hand holds, per joint (empty: no grip)."""
    stiffness_n_m_per_rad: Floats = msgspec.field(default_factory=list)
    """The grip's stiffness per joint (>= 0; empty: 0)."""
    damping_n_m_s_per_rad: Floats = msgspec.field(default_factory=list)
    """The grip's damping per joint (>= 0; empty: 0); also applies without ``hold_q_rad``."""
    max_torque_n_m: Floats = msgspec.field(default_factory=list)
    """Limit of the grip's spring torque per joint (>= 0; empty: unlimited)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_finite("torque_n_m", self.torque_n_m)
        _check_finite("force_n", self.force_n)
        if len(self.force_n) != 3:
            raise ValueError(f"force_n needs 3 components, got {len(self.force_n)}")
        for name in ("hold_q_rad", "stiffness_n_m_per_rad", "damping_n_m_s_per_rad", "max_torque_n_m"):
            _check_finite(name, getattr(self, name))
        for name in ("stiffness_n_m_per_rad", "damping_n_m_s_per_rad", "max_torque_n_m"):
            if any(v < 0.0 for v in getattr(self, name)):
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if any(self.stiffness_n_m_per_rad) and not self.hold_q_rad:
            raise ValueError("stiffness_n_m_per_rad needs hold_q_rad (the pose the hand holds)")

    def joint_fields(self) -> dict[str, list]:
        grip = {
            n: getattr(self, n)
            for n in ("hold_q_rad", "stiffness_n_m_per_rad", "damping_n_m_s_per_rad", "max_torque_n_m")
            if getattr(self, n)
        }
        return {"torque_n_m": self.torque_n_m, **grip}

    @property
    def grips(self) -> bool:
        """True when the input holds or damps any joint."""
        return any(self.stiffness_n_m_per_rad) or any(self.damping_n_m_s_per_rad)


class PolicyAction(_Message):
    """``igbt/<rig>/<follower>/policy``: a policy's target for one follower arm (``igbt rollout``,
    the LeRobot plugin's ``igbt_follower.send_action``).

    The coordinator takes it only while the follower's pair is in ``policy`` source
    (``ControlRequest.source``), interpolates between the policy's targets at its own rate
    (server/control/policy.py) and sends the result as the follower's command, through the
    follower agent's clamps. No fresh action within the policy deadman: the follower holds.
    """

    wire_required: ClassVar[tuple[str, ...]] = ("*",)
    joint_field_names: ClassVar[tuple[str, ...]] = ("goal_position_rad",)

    arm: Name
    """The follower arm this target is for."""
    goal_position_rad: Joints
    """The policy's target per joint (rad, the follower's joint space)."""
    rate_hz: Annotated[float, msgspec.Meta(ge=0.0, le=1e4)] = 0.0
    """The policy's rate, which sets the interpolation's period (0: the coordinator estimates it
    from the arrivals)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_finite("goal_position_rad", self.goal_position_rad)


SimFaultName = Literal[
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
]


class SimFaultRequest(_Message):
    """``igbt/<rig>/<arm>/sim/fault`` put: inject a fault into an emulated bus (tests, soak).

    drop / corrupt: the next ``count`` status packets (of ``dxl_id``, or any when -1) are not
    sent / go out with a bad CRC; unplug / replug / power_cycle: the whole bus; overload,
    overheat, electrical_shock: latch that hardware error on ``dxl_id`` (torque off until a
    reboot); freeze / unfreeze: ``dxl_id`` stops / resumes answering.
    """

    arm: Name
    fault: SimFaultName
    dxl_id: Annotated[int, msgspec.Meta(ge=-1, le=253)] = -1
    count: int = 1
    duration_ms: float = 0.0
    """freeze: unfreeze by itself after this long, timed by the emulator (0: until an unfreeze)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.count < 1 or self.count > 100_000:
            raise ValueError(f"count must be 1..100000, got {self.count}")
        if not (0.0 <= self.duration_ms <= 60_000.0):
            raise ValueError(f"duration_ms must be 0..60000, got {self.duration_ms}")
        if self.fault in ("overload", "overheat", "electrical_shock", "freeze", "unfreeze") and self.dxl_id < 0:
            raise ValueError(f"fault {self.fault!r} needs a dxl_id")


class SimWorldState(_Message):
    """``igbt/<rig>/<arm>/sim/world``: ground truth of an emulated arm (tests, UI), about 50 Hz."""

    arm: Name
    q_rad: Floats
    dq_rad_s: Floats
    contact_torque_n_m: Floats
    external_torque_n_m: Floats
    sim_time_s: float
    contact_force_n: Floats = msgspec.field(default_factory=list)
    """Total force (x, y, z, N, the arm's base frame) the Cartesian obstacles exert on the arm in
    the last step; empty for a world without them (the single link)."""
    contact_frame: Text = ""
    """The collision sphere's frame that carries most of that force ("" while nothing touches)."""


RecorderAction = Literal["record", "next", "stop", "discard", "mark_failed", "quit"]
RecorderPhase = Literal["idle", "recording", "resetting", "saving", "done", "error"]


class RecorderControl(_Message):
    """``igbt/<rig>/recorder/control`` put: the UI's (or a script's) recording buttons.

    record: start an episode now (also ends a reset period early); next: save the episode in
    progress and go on (to the reset period); stop: save the episode in progress and stay
    idle; discard: drop the episode in progress (redo); mark_failed: the episode in progress
    will be saved with success = false; quit: stop and end the recording session.
    """

    action: RecorderAction
    notes: Text = ""
    """Operator notes stored with the episode in progress (empty: keep them)."""


class RecorderStatus(_Message):
    """``igbt/<rig>/recorder/status``: the recorder's state, about 5 Hz and on every change."""

    max_payload_bytes: ClassVar[int] = MAX_STATUS_PAYLOAD_BYTES

    rig: Name
    dataset: Text
    """Dataset folder on the recorder's machine."""
    task: Text
    phase: RecorderPhase
    episode_index: Count
    """Index of the episode in progress or next to record."""
    episodes_saved: Count
    """Episodes saved in this session."""
    episodes_total: Count
    """Episodes in the dataset (including earlier sessions)."""
    episodes_target: Count
    """Episodes this session means to record (0: until stopped)."""
    elapsed_s: float
    """Time in the current phase."""
    phase_time_s: float
    """Length of the current phase when it ends by itself (episode or reset time; 0: no limit)."""
    frames: Count
    """Frames in the episode in progress."""
    fps: float
    """Dataset frame rate."""
    success: bool = True
    """Of the episode in progress: false after mark_failed."""
    stale_frames: Count = 0
    """Frames of the episode in progress sampled while an arm's state was older than stale_ms."""
    message: Text = ""
    """Last event or error, for the banner."""
    late_frames: Count = 0
    """Frames of the episode in progress the sampler reached late and filled from the newest data."""
    fault_frames: Count = 0
    """Frames of the episode in progress sampled while an arm reported a latched fault."""
    max_stale_fraction: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.05
    """Above this share of stale frames an episode is saved as not success (``--max-stale-fraction``)."""
    quality: Text = ""
    """Why the episode in progress will be saved as not success (stale frames, a fault); empty while
    its frames are fine. An operator's mark_failed shows in ``success``, not here."""


M = TypeVar("M", bound=_Message)


class RejectedMessage(ValueError):
    """A message failed validation; ``reason`` is the counter key."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


HEADER_FIELDS = ("schema", "seq", "stamp_ns", "instance")


def _wire_type(kind: type[M]) -> type[M]:
    """``kind`` with no defaults for the fields a decoded message must carry: the header, and every
    field where ``kind.wire_required`` is ``("*",)``. A subclass, so what it decodes is a ``kind``."""
    required = kind.wire_required
    fields = [
        f for f in msgspec.structs.fields(kind) if f.name in HEADER_FIELDS or required == ("*",) or f.name in required
    ]
    hints = {f.name: f.type for f in fields}
    wire = msgspec.defstruct(
        kind.__name__,
        [(f.name, hints[f.name]) for f in fields],
        bases=(kind,),
        kw_only=True,
        forbid_unknown_fields=True,
        omit_defaults=False,
        module=kind.__module__,
    )
    return cast("type[M]", wire)  # defstruct is typed to return type[Struct]; bases=(kind,) makes it a kind


class WireDecoder(Generic[M]):
    """Decode one message type, check it and count what it rejects.

    ``n_joints`` (optional) is the joint count every per-joint list must have.
    ``decode`` raises :class:`RejectedMessage`; ``try_decode`` returns None and
    counts instead. Checked: the payload's size, every field's type and range (the
    annotations above), the fields a sender must send, finite numbers, the joint count, and
    that the stamp is not ahead of this process's rig clock by more than :data:`FUTURE_TOLERANCE_NS`
    (except for the clock exchange's own messages, :attr:`_Message.checks_future`).
    """

    def __init__(self, kind: type[M], n_joints: int | None = None, counts: Counter | None = None) -> None:
        self.kind = kind
        self.n_joints = n_joints
        self.max_bytes = kind.max_payload_bytes
        self._decoder = msgspec.msgpack.Decoder(_wire_type(kind))
        self.counts: Counter = Counter() if counts is None else counts
        self._check_floats = bool(_unchecked_fields(kind))
        """Some float the decoder's bounds do not cover (else msgspec refused NaN and inf already)."""
        self._joint_names = kind.joint_field_names
        """Per-joint fields named by the type (no dict per message); else ask ``joint_fields()``."""

    def decode(self, payload: bytes) -> M:
        if len(payload) > self.max_bytes:
            raise RejectedMessage("too_large", f"{len(payload)} bytes, at most {self.max_bytes}")
        try:
            msg = self._decoder.decode(payload)
        except msgspec.ValidationError as exc:
            raise RejectedMessage("invalid", str(exc)) from None
        except msgspec.DecodeError as exc:
            raise RejectedMessage("malformed", str(exc)) from None
        if self._check_floats:  # every message type, not only those with their own checks (on decode
            try:  # only: a sender's own status with an inf must not raise inside its publisher)
                _check_all_finite(msg)
            except ValueError as exc:
                raise RejectedMessage("invalid", str(exc)) from None
        ahead_ns = msg.stamp_ns - rig_clock.now_ns()
        if ahead_ns > FUTURE_TOLERANCE_NS and self.kind.checks_future:
            raise RejectedMessage(
                "future",
                f"stamp_ns is {ahead_ns / 1e9:.3f} s ahead of this process's rig clock "
                f"(at most {FUTURE_TOLERANCE_NS / 1e9:g} s): "
                + (
                    "the sender does not stamp with the coordinator's clock (agents/rig_clock.py)"
                    if rig_clock.CLOCK.synced
                    else "this process has no estimate of the coordinator's clock yet"
                ),
            )
        source = getattr(msg, "source_stamp_ns", -1)
        if source != -1 and not STAMP_MIN_NS <= source <= msg.stamp_ns + FUTURE_TOLERANCE_NS:
            raise RejectedMessage(
                "invalid", f"source_stamp_ns {source} is not -1 and not a stamp at or before the message's own stamp_ns"
            )
        if self.n_joints is not None:
            n = self.n_joints
            for name in self._joint_names:
                if len(getattr(msg, name)) != n:
                    raise RejectedMessage("joint_count", f"{name} has {len(getattr(msg, name))} entries, expected {n}")
            if not self._joint_names:
                for name, values in msg.joint_fields().items():
                    if len(values) != n:
                        raise RejectedMessage("joint_count", f"{name} has {len(values)} entries, expected {n}")
        return msg

    def try_decode(self, payload: bytes) -> M | None:
        try:
            return self.decode(payload)
        except RejectedMessage as exc:
            self.counts[f"{self.kind.__name__}.{exc.reason}"] += 1
            return None


class SenderGuard:
    """Which messages of one key to take, by sender ``instance`` and ``seq`` (docs/protocol.md).

    The current sender's messages are taken when their ``seq`` is newer than the last taken,
    and not further ahead than :data:`SEQ_RATE_MAX_HZ` times the time since then plus
    :data:`SEQ_SLACK` (``.seq_jump``): a forged ``seq`` near :data:`SEQ_MAX` cannot lock the
    real sender out. Another instance (a restarted sender, or a forger) is taken only once the
    current one has been silent for ``silence_s`` or :meth:`release` was called (its liveliness
    token went away); until then its messages are refused (``.foreign_instance``).

    A forger who copies the current instance and runs ahead of the real sender makes the real
    sender's messages arrive as duplicates: :data:`CONFLICT_REFUSALS` refusals of the current
    instance within :data:`CONFLICT_WINDOW_S` make :meth:`conflict` say so for
    :data:`CONFLICT_HOLD_S` after the last one, and receivers then act on nothing from that key.
    """

    def __init__(self, silence_s: float = SENDER_SILENCE_S) -> None:
        self.silence_s = silence_s
        self.instance = 0
        self.seq = -1
        self.t_accepted = -math.inf
        self._refused: deque[float] = deque(maxlen=CONFLICT_REFUSALS)
        self._conflict_until = -math.inf

    def check(self, msg: _Message, now_s: float) -> str:
        """ "" and the message becomes the newest taken, or the counter key of why it is refused."""
        since = now_s - self.t_accepted
        if msg.instance != self.instance:
            if since < self.silence_s:
                return "foreign_instance"
        elif msg.seq <= self.seq:
            return self._refuse("out_of_order", now_s)
        elif msg.seq - self.seq > SEQ_SLACK + SEQ_RATE_MAX_HZ * since:
            return self._refuse("seq_jump", now_s)
        self.instance, self.seq, self.t_accepted = msg.instance, msg.seq, now_s
        return ""

    def _refuse(self, why: str, now_s: float) -> str:
        self._refused.append(now_s)
        if len(self._refused) == CONFLICT_REFUSALS and now_s - self._refused[0] <= CONFLICT_WINDOW_S:
            self._conflict_until = now_s + CONFLICT_HOLD_S
        return why

    def conflict(self, now_s: float) -> str:
        """Why nothing from this key may be acted on now ("" when all is well)."""
        if now_s < self._conflict_until:
            return (
                f"two senders share instance {self.instance} ({CONFLICT_REFUSALS} duplicates or jumps within "
                f"{CONFLICT_WINDOW_S:g} s): forged traffic? Check who publishes; access control stops it"
            )
        return ""

    def release(self) -> None:
        """The current sender is gone (its liveliness token was withdrawn): take the next instance at once."""
        self.t_accepted = -math.inf


_encoder = msgspec.msgpack.Encoder()


def encode(msg: _Message) -> bytes:
    """MessagePack bytes of ``msg`` (a map with field names as keys)."""
    return _encoder.encode(msg)


def key(rig: str, *parts: str) -> str:
    """A key expression under ``igbt/<rig>/``, e.g. ``key("aloha", "left_leader", "state")``.

    A part may be the wildcard ``*`` or ``**`` (for subscribing); any other part must
    be a plain name.
    """
    for i, p in enumerate((rig, *parts)):
        if i > 0 and p in ("*", "**"):
            continue
        if not p or any(c in p for c in "/*$?#"):
            raise ValueError(f"key part {p!r} must be non-empty and free of / * $ ? #")
    return "/".join(("igbt", rig, *parts))
