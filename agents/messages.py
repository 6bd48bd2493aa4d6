"""The wire contract: every message that crosses Zenoh, and how it is checked.

This module owns the wire messages; nothing else defines one. Each message is
a msgspec Struct encoded as a MessagePack map with a schema version
(``schema``), a per-sender sequence number (``seq``) and a timestamp
(``stamp_ns``, ``time.time_ns()`` of the sender). Latest wins: receivers drop
anything whose ``seq`` is not newer than the last they accepted.

Decoding rejects unknown fields, missing fields, wrong types, another schema
version, wrong joint counts and non-finite numbers. :class:`WireDecoder`
counts each rejection by reason so the coordinator can publish the counts.
Key expressions are built by :func:`key` from the rig name (docs/protocol.md).
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Generic, Literal, TypeVar

import msgspec

SCHEMA_VERSION = 1
SCALE_MIN, SCALE_MAX = 1e-3, 1e3
"""Bounds of ``ControlRequest`` alpha (|alpha| <= max) and beta (min <= |beta| <= max)."""

ModeName = Literal["spbt", "frbt", "igbt"]


def _check_finite(name: str, values) -> None:
    for v in values:
        if not math.isfinite(v):
            raise ValueError(f"{name} contains a non-finite number ({v})")


def _check_all_finite(struct: msgspec.Struct, where: str = "") -> None:
    """Every float in ``struct`` (in lists, dict values and nested structs too) is finite."""
    for name in struct.__struct_fields__:
        v = getattr(struct, name)
        if isinstance(v, float):
            if not math.isfinite(v):
                raise ValueError(f"{where}{name} is not a finite number ({v})")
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
    seq: int
    """Sequence number, increasing per sender."""
    stamp_ns: int
    """Sender's wall clock (``time.time_ns()``) when the message was made."""

    def __post_init__(self) -> None:
        if self.schema != SCHEMA_VERSION:
            raise ValueError(f"schema {self.schema} is not supported (this build speaks {SCHEMA_VERSION})")
        if self.seq < 0:
            raise ValueError(f"seq must be >= 0, got {self.seq}")


class ArmState(_Message):
    """``igbt/<rig>/<arm>/state``: published by an agent every tick."""

    arm: str
    q_rad: list[float]
    """Joint positions after offset and sign."""
    dq_rad_s: list[float]
    current_a: list[float]
    """Present Current; for joints that cannot measure it, an estimate from Present Load."""
    hardware_error: list[int]
    """Hardware Error Status (register 70) bits per joint; 0 = healthy."""
    operating_mode: list[int]
    """Operating Mode register value per joint."""
    torque_on: list[bool]
    goal_position_rad: list[float]
    """The goal actually written this tick (after clamping)."""
    goal_current_a: list[float]
    """The goal current / current limit actually written this tick."""
    command_seq: int = -1
    """``seq`` of the command applied this tick (-1: none yet)."""
    holding: bool = False
    """True while the agent ignores commands and holds (deadman, fault, stop, start-up, ramp)."""
    hold_reason: str = ""
    """Why it holds, e.g. "deadman: no command for 60 ms"; empty when not holding."""
    fault: str = ""
    """A fault that latches until an operator acts (hardware error, bus lost); empty when healthy."""
    bus_errors: int = 0
    """Transient bus errors so far (retried within budget)."""
    tick_rate_hz: float = 0.0
    """Achieved loop rate over the last second."""
    latency_ns: int = -1
    """On a leader: follower bus read to this bus write, from the applied command (-1: unknown)."""
    rejected: int = 0
    """Messages this agent rejected so far (malformed, out of order, late, wrong arm...)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("q_rad", "dq_rad_s", "current_a", "goal_position_rad", "goal_current_a"):
            _check_finite(name, getattr(self, name))
        _check_finite("tick_rate_hz", (self.tick_rate_hz,))

    @property
    def n_joints(self) -> int:
        return len(self.q_rad)

    def joint_fields(self) -> dict[str, list]:
        return {n: getattr(self, n) for n in ("q_rad", "dq_rad_s", "current_a", "hardware_error",
                                              "operating_mode", "torque_on", "goal_position_rad",
                                              "goal_current_a")}


class ArmCommand(_Message):
    """``igbt/<rig>/<arm>/command``: published by the coordinator for one arm."""

    arm: str
    operating_mode: int
    """Operating Mode the arm must be in (0 current, 5 current-based position)."""
    goal_position_rad: list[float]
    goal_current_a: list[float]
    """Mode 0: the current to apply. Mode 5: the current limit (the IGBT gate)."""
    source_stamp_ns: int = -1
    """``stamp_ns`` of the peer's state this command was computed from (for latency)."""
    hold: bool = False
    """Stop button / fault: hold position (follower) or close the gate (leader)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_finite("goal_position_rad", self.goal_position_rad)
        _check_finite("goal_current_a", self.goal_current_a)
        if len(self.goal_position_rad) != len(self.goal_current_a):
            raise ValueError(f"goal_position_rad has {len(self.goal_position_rad)} joints but "
                             f"goal_current_a has {len(self.goal_current_a)}")

    @property
    def n_joints(self) -> int:
        return len(self.goal_position_rad)

    def joint_fields(self) -> dict[str, list]:
        return {"goal_position_rad": self.goal_position_rad, "goal_current_a": self.goal_current_a}


class ControlRequest(_Message):
    """``igbt/<rig>/control`` put: change settings live. Absent fields stay as they are."""

    mode: ModeName | None = None
    pair: str | None = None
    """Pair to change (its name); None: every pair. Only alpha/beta are per pair."""
    alpha: list[float] | None = None
    beta: list[float] | None = None
    feedforward: bool | None = None
    stop: bool | None = None
    """True: every arm into its safe hold; False: release the stop."""
    torque: dict[str, bool] | None = None
    """Per arm name: torque on (True) or off (False)."""
    recover: list[str] | None = None
    """Arms to recover from a latched fault: reboot the motors with a hardware error (or wait for a
    lost bus to answer again), Goal Position = Present Position, torque on. Never automatic."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("alpha", "beta"):
            v = getattr(self, name)
            if v is not None:
                _check_finite(name, v)
        if self.beta is not None and any(b == 0 for b in self.beta):
            raise ValueError("beta must be non-zero per joint")
        # finite is not enough: beta 5e-324 made y_f / beta infinite, alpha 1e308 an infinite gate
        if self.alpha is not None and any(abs(a) > SCALE_MAX for a in self.alpha):
            raise ValueError(f"alpha must be within +-{SCALE_MAX:g} per joint")
        if self.beta is not None and any(not SCALE_MIN <= abs(b) <= SCALE_MAX for b in self.beta):
            raise ValueError(f"|beta| must be within {SCALE_MIN:g}..{SCALE_MAX:g} per joint")


class PairSettings(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    name: str
    leader: str
    follower: str
    alpha: list[float]
    beta: list[float]


class ControlSettings(_Message):
    """Reply to a query on ``igbt/<rig>/control``: the settings in force."""

    rig: str
    mode: ModeName
    feedforward: bool
    stopped: bool
    pairs: list[PairSettings]


class PairStatus(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    name: str
    gate_a: list[float]
    """Current IGBT gate ``|alpha (i_f - i_ff)|`` per joint (0 when closed)."""
    feedforward_a: list[float]
    """Gravity feedforward ``i_ff`` per joint."""
    follower_current_a: list[float]
    leader_current_a: list[float]
    gated_off: bool
    """True while the pair's gate is forced shut (stale state, fault, stop)."""
    reason: str = ""


class CoordinatorStatus(_Message):
    """``igbt/<rig>/coordinator/status``: at least 50 Hz."""

    rig: str
    mode: ModeName
    feedforward: bool
    stopped: bool
    pairs: list[PairStatus]
    rate_hz: float
    """Achieved command rate over the last second."""
    state_age_ms: dict[str, float]
    """Per arm: age of the newest state at the last tick."""
    latency_ms: dict[str, float]
    """Per arm: latest reported latency (leader: follower read to leader write)."""
    rejected: dict[str, int]
    """Rejected messages by reason, all keys together."""
    alive: dict[str, bool]
    """Per process name: liveliness token present."""
    faults: list[str]


class SimOperatorInput(_Message):
    """``igbt/<rig>/<arm>/sim/operator``: a virtual operator's push on an emulated arm.

    Only emulated buses listen to it; it replaces the previous input (an input without a
    grip lets go). The grip is a hand's impedance that the emulator evaluates in every
    physics step (agents/sim/hand.py): ``clip(K (hold - q), +-max) - D dq`` per joint, so a
    script can hold and damp a joint without sampling it over the network.
    """

    arm: str
    torque_n_m: list[float]
    """External torque per joint."""
    frame: str = ""
    """Optional frame of the arm's URDF where ``force_n`` acts (through the Jacobian transpose)."""
    force_n: list[float] = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0])
    hold_q_rad: list[float] = msgspec.field(default_factory=list)
    """The grip: pose the hand holds, per joint (empty: no grip)."""
    stiffness_n_m_per_rad: list[float] = msgspec.field(default_factory=list)
    """The grip's stiffness per joint (>= 0; empty: 0)."""
    damping_n_m_s_per_rad: list[float] = msgspec.field(default_factory=list)
    """The grip's damping per joint (>= 0; empty: 0); also applies without ``hold_q_rad``."""
    max_torque_n_m: list[float] = msgspec.field(default_factory=list)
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
        grip = {n: getattr(self, n) for n in ("hold_q_rad", "stiffness_n_m_per_rad", "damping_n_m_s_per_rad",
                                              "max_torque_n_m") if getattr(self, n)}
        return {"torque_n_m": self.torque_n_m, **grip}

    @property
    def grips(self) -> bool:
        """True when the input holds or damps any joint."""
        return any(self.stiffness_n_m_per_rad) or any(self.damping_n_m_s_per_rad)


SimFaultName = Literal["drop", "corrupt", "unplug", "replug", "power_cycle", "overload", "overheat",
                       "electrical_shock", "freeze", "unfreeze"]


class SimFaultRequest(_Message):
    """``igbt/<rig>/<arm>/sim/fault`` put: inject a fault into an emulated bus (tests, soak).

    drop / corrupt: the next ``count`` status packets (of ``dxl_id``, or any when -1) are not
    sent / go out with a bad CRC; unplug / replug / power_cycle: the whole bus; overload,
    overheat, electrical_shock: latch that hardware error on ``dxl_id`` (torque off until a
    reboot); freeze / unfreeze: ``dxl_id`` stops / resumes answering.
    """

    arm: str
    fault: SimFaultName
    dxl_id: int = -1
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

    arm: str
    q_rad: list[float]
    dq_rad_s: list[float]
    contact_torque_n_m: list[float]
    external_torque_n_m: list[float]
    sim_time_s: float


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
    notes: str = ""
    """Operator notes stored with the episode in progress (empty: keep them)."""


class RecorderStatus(_Message):
    """``igbt/<rig>/recorder/status``: the recorder's state, about 5 Hz and on every change."""

    rig: str
    dataset: str
    """Dataset folder on the recorder's machine."""
    task: str
    phase: RecorderPhase
    episode_index: int
    """Index of the episode in progress or next to record."""
    episodes_saved: int
    """Episodes saved in this session."""
    episodes_total: int
    """Episodes in the dataset (including earlier sessions)."""
    episodes_target: int
    """Episodes this session means to record (0: until stopped)."""
    elapsed_s: float
    """Time in the current phase."""
    phase_time_s: float
    """Length of the current phase when it ends by itself (episode or reset time; 0: no limit)."""
    frames: int
    """Frames in the episode in progress."""
    fps: float
    """Dataset frame rate."""
    success: bool = True
    """Of the episode in progress: false after mark_failed."""
    stale_frames: int = 0
    """Frames of the episode in progress sampled while an arm's state was older than stale_ms."""
    message: str = ""
    """Last event or error, for the banner."""


M = TypeVar("M", bound=_Message)


class RejectedMessage(ValueError):
    """A message failed validation; ``reason`` is the counter key."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


class WireDecoder(Generic[M]):
    """Decode one message type, check it and count what it rejects.

    ``n_joints`` (optional) is the joint count every per-joint list must have.
    ``decode`` raises :class:`RejectedMessage`; ``try_decode`` returns None and
    counts instead.
    """

    def __init__(self, kind: type[M], n_joints: int | None = None, counts: Counter | None = None) -> None:
        self.kind = kind
        self.n_joints = n_joints
        self._decoder = msgspec.msgpack.Decoder(kind)
        self.counts: Counter = Counter() if counts is None else counts

    def decode(self, payload: bytes) -> M:
        try:
            msg = self._decoder.decode(payload)
        except msgspec.ValidationError as exc:
            raise RejectedMessage("invalid", str(exc)) from None
        except msgspec.DecodeError as exc:
            raise RejectedMessage("malformed", str(exc)) from None
        try:   # every message type, not only those with their own checks (on decode only: a sender's
            _check_all_finite(msg)   # own status with an inf must not raise inside its publisher)
        except ValueError as exc:
            raise RejectedMessage("invalid", str(exc)) from None
        if self.n_joints is not None and hasattr(msg, "joint_fields"):
            for name, values in msg.joint_fields().items():
                if len(values) != self.n_joints:
                    raise RejectedMessage(
                        "joint_count", f"{name} has {len(values)} entries, expected {self.n_joints}")
        return msg

    def try_decode(self, payload: bytes) -> M | None:
        try:
            return self.decode(payload)
        except RejectedMessage as exc:
            self.counts[f"{self.kind.__name__}.{exc.reason}"] += 1
            return None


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
