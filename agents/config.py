"""Rig configuration: one TOML file per rig, decoded by msgspec into frozen Structs.

A rig has named arms (each one Dynamixel bus, a leader or a follower), pairs
that couple a leader with a follower, the coordinator's settings and the Zenoh
settings. Every process of the rig reads the same file: an agent uses its arm's
table, the coordinator the pairs, the UI everything.

Errors name the file, the key, what was found and what is valid, e.g.
``configs/x.toml: Expected `int`, got `str` - at `$.arms.leader.bus.joints[0].dxl_id```.
Every number has a range (msgspec constraints on the fields; ranges that depend on another
field in :func:`validate`); a value outside it is refused with the value and the range, e.g.
``Expected `float` > 0.0 - at `$.arms.leader.ramp_speed_rad_s`; got -1, allowed range (0, 5]``.
Relative paths in the file (URDFs) are relative to the file.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import msgspec
from msgspec import Meta

from agents import resources
from agents.config_checks import check_joint_limits_given, describe_decode_error, urdf_joint_names
from agents.dynamixel.config import BusConfig
from agents.dynamixel.table import MODELS
from agents.errors import ConfigError
from agents.messages import SCALE_MAX, SCALE_MIN
from agents.sim.world_config import SingleLinkConfig, UrdfArmConfig
from agents.zenoh_session import ZenohConfig

MAX_SPEED_RAD_S = 20.0
"""Upper bound of ``max_speed_rad_s``: about twice the no-load speed of the fastest motor a
follower uses (XL330-M288, 10.8 rad/s in agents/dynamixel/table.py)."""
MAX_RAMP_SPEED_RAD_S = 5.0
"""Upper bound of ``ramp_speed_rad_s``: a ramp is an unattended move."""

Role = Literal["leader", "follower"]
ModeName = Literal["spbt", "frbt", "igbt"]


class OperatorConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A scripted operator pushing an emulated leader (experiments, demos)."""

    torque_n_m: list[Annotated[float, Meta(ge=-50.0, le=50.0)]] = msgspec.field(default_factory=list)
    """Constant torque per joint from ``start_s``; empty = no scripted operator."""
    start_s: Annotated[float, Meta(ge=0.0, le=3600.0)] = 0.0


class SimConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How an arm is emulated when its agent runs with ``--sim``."""

    world: Literal["single_link", "urdf_arm"] = "single_link"
    single_link: SingleLinkConfig = SingleLinkConfig()
    urdf_arm: UrdfArmConfig | None = None
    """Physics of a multi-joint arm; its URDF is the arm's ``urdf`` unless given here."""
    edge_rate_hz: Annotated[float, Meta(ge=10.0, le=20_000.0)] = 2000.0
    wire_timing: bool = False
    operator: OperatorConfig = OperatorConfig()


class BasePose(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Where an arm's base stands in the rig's world frame (z up): for the 3D view and the
    synthetic cameras only; the control laws work in each arm's joint space."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    """Rotation of the base about z (0: the arm's x axis along the world's)."""

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (*self.xyz_m, self.yaw_deg)):
            raise ConfigError(
                f"base: xyz_m={list(self.xyz_m)}, yaw_deg={self.yaw_deg} must be finite numbers "
                "(metres and degrees), e.g. base = { xyz_m = [0.0, 0.5, 0.0], yaw_deg = 0.0 }"
            )


class ArmConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One arm: its bus, its loop and its safety settings."""

    role: Role
    bus: BusConfig
    rate_hz: Annotated[float, Meta(ge=1.0, le=2000.0)] = 500.0
    """Agent loop rate (one read and one write per tick), 100..1000 Hz."""
    deadman_ms: Annotated[float, Meta(gt=0.0, le=5000.0)] = 50.0
    """No fresh command for this long: the follower holds, the leader's gate closes."""
    tick: Literal["auto", "rate", "command"] = "auto"
    """When the loop ticks. ``rate``: on a fixed grid at ``rate_hz``. ``command``: as soon as a
    command arrives (at most twice ``rate_hz``), the grid being the fallback when none comes.
    ``auto``: ``command`` for a leader (its commands come from its follower's states, so it ticks
    phase-locked to its follower and writes the gate without waiting up to a period), else ``rate``."""
    max_step_rad: Annotated[float, Meta(gt=0.0, le=math.pi)] = 0.05
    """Largest change of goal position per tick."""
    max_speed_rad_s: Annotated[float, Meta(gt=0.0, le=MAX_SPEED_RAD_S)] = 6.0
    """Largest speed of the goal position, per joint, whatever the commands ask (a forged or
    broken command stream included): the goal moves at most ``max_speed_rad_s / rate_hz`` a tick."""
    start: Literal["refuse", "ramp"] = "ramp"
    """Follower far from the leader at start or after reconnect: refuse (hold and say which joints) or ramp."""
    start_tolerance_rad: Annotated[float, Meta(gt=0.0, le=0.5)] = 0.15
    """Closer than this on every joint: start tracking at once (no ramp); below ``max_ramp_rad``."""
    ramp_speed_rad_s: Annotated[float, Meta(gt=0.0, le=MAX_RAMP_SPEED_RAD_S)] = 0.5
    """Speed of a start ramp; at most ``max_speed_rad_s``."""
    max_ramp_rad: Annotated[float, Meta(gt=0.0, le=2.0 * math.pi)] = 1.5
    """A ramp toward a target farther than this (on any joint) is refused with a message, never started."""
    on_exit: Literal["hold", "park"] = "hold"
    """Before torque off at shutdown: hold where it is, or drive to ``park_q_rad`` first."""
    park_q_rad: list[float] | None = None
    """Where ``on_exit = 'park'`` drives the arm, one angle per joint, inside the joint limits."""
    park_time_s: Annotated[float, Meta(gt=0.0, le=60.0)] = 2.0
    urdf: str | None = None
    """The arm's URDF (relative to the config file)."""
    base: BasePose | None = None
    """Where the arm stands (UI, synthetic cameras); None: the UI lays the arms out in a row."""
    sim: SimConfig = SimConfig()

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.bus.joints]

    @property
    def n_joints(self) -> int:
        return len(self.bus.joints)


class PairConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A leader coupled to a follower, joint by joint in the order of their buses."""

    name: str = "pair"
    leader: str
    follower: str
    alpha: list[Annotated[float, Meta(ge=-SCALE_MAX, le=SCALE_MAX)]] | None = None
    """Force scale per joint; default: ratio of the motors' nominal max torques (leader/follower).
    |alpha| <= SCALE_MAX, the bound a ControlRequest's alpha has on the wire (agents/messages.py)."""
    beta: list[Annotated[float, Meta(ge=-SCALE_MAX, le=SCALE_MAX)]] | None = None
    """Position scale per joint (follower = beta * leader); default 1. SCALE_MIN <= |beta| <=
    SCALE_MAX, as on the wire (validate() checks the lower bound)."""
    feedforward: bool = True
    """Gravity feedforward from the follower's URDF."""


class CoordinatorConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    mode: ModeName = "igbt"
    rate_hz: Annotated[float, Meta(ge=10.0, le=5000.0)] | None = None
    """Fixed high-level rate; None = compute on every new state."""
    stale_ms: Annotated[float, Meta(gt=0.0, le=5000.0)] = 30.0
    """A state older than this is never acted on: the pair's gate closes."""
    status_rate_hz: Annotated[float, Meta(ge=1.0, le=1000.0)] = 50.0
    """Status publications per second; the same loop gates stale pairs off."""
    max_feedforward_a: Annotated[float, Meta(gt=0.0, le=20.0)] = 2.0
    """Feedforward above this (or non-finite) is treated as a model fault: fall back to zero."""
    delay_compensation: Literal["auto", "off"] = "auto"
    """``auto``: under IGBT, shape the leader's gate with the measured network delay once it is
    above ``delay_compensation_min_ms`` one-way (server/control/delay_shaping.py, docs/delay.md);
    ``off``: plain IGBT whatever the delay (the UI warns when the delay leaves its safe envelope)."""
    delay_compensation_min_ms: Annotated[float, Meta(ge=0.0, le=1000.0)] = 2.0
    """One-way delays below this count as none (a LAN, or one host): plain IGBT, bit for bit."""


class CameraConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A camera recorded with the demonstrations (``[cameras.NAME]``)."""

    kind: Literal["opencv", "synthetic"] = "opencv"
    """``opencv``: a real camera through OpenCV; ``synthetic``: a rendering of the emulated scene."""
    device: str = "0"
    """OpenCV: a device index ("0"), a path (/dev/video0, /dev/v4l/by-id/...) or a stream URL."""
    width_px: Annotated[int, Meta(ge=16, le=4096)] = 640
    height_px: Annotated[int, Meta(ge=16, le=4096)] = 480
    fps: Annotated[float, Meta(ge=1.0, le=240.0)] = 30.0
    eye_m: list[Annotated[float, Meta(ge=-100.0, le=100.0)]] = msgspec.field(default_factory=lambda: [0.9, -0.9, 0.7])
    """Synthetic: where the virtual camera sits, in the UI's world frame."""
    target_m: list[Annotated[float, Meta(ge=-100.0, le=100.0)]] = msgspec.field(
        default_factory=lambda: [0.0, 0.0, 0.15]
    )
    """Synthetic: the point it looks at."""
    fov_deg: Annotated[float, Meta(ge=1.0, le=170.0)] = 60.0
    """Synthetic: vertical field of view."""
    arms: list[str] = msgspec.field(default_factory=list)
    """Synthetic: the arms it draws; empty = every arm."""


class RecordingConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How demonstrations are recorded (``igbt record``)."""

    fps: Annotated[float, Meta(ge=1.0, le=1000.0)] = 50.0
    """Dataset frame rate, sampled from the faster control loop."""
    force_action: bool = False
    """Also record the leader's currents as a force action (``action.effort``, Bi-ACT style)."""
    episode_time_s: Annotated[float, Meta(gt=0.0, le=86_400.0)] = 30.0
    reset_time_s: Annotated[float, Meta(ge=0.0, le=3600.0)] = 10.0
    codec: Literal["h264", "av1"] = "h264"
    """Camera video codec: h264 (libx264, a third of AV1's CPU) or av1 (libsvtav1, LeRobot's default)."""
    nice: Annotated[int, Meta(ge=0, le=19)] = 10
    """The recorder lowers its own CPU priority by this much so the control loop keeps its share."""


class RigConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    name: str
    description: str = ""
    arms: dict[str, ArmConfig]
    pairs: list[PairConfig]
    coordinator: CoordinatorConfig = CoordinatorConfig()
    zenoh: ZenohConfig = ZenohConfig()
    cameras: dict[str, CameraConfig] = msgspec.field(default_factory=dict)
    recording: RecordingConfig = RecordingConfig()
    path: str = ""
    """Where the file was loaded from (set by :func:`load_rig`, not written in files)."""

    def arm(self, name: str) -> ArmConfig:
        try:
            return self.arms[name]
        except KeyError:
            raise ConfigError(
                f"{self.path or 'rig ' + self.name}: no arm {name!r}; arms: {', '.join(self.arms)}"
            ) from None

    def resolve(self, relative: str) -> str:
        """A path from the file, made absolute against the file's folder."""
        base = Path(self.path).parent if self.path else Path.cwd()
        return str((base / relative).resolve())


def _fail(path: str, key: str, problem: str) -> ConfigError:
    return ConfigError(f"{path}: {key}: {problem}")


def validate(rig: RigConfig) -> RigConfig:
    """Checks across tables that the types alone cannot express."""
    p = rig.path or f"rig {rig.name!r}"
    if not rig.name or any(c in rig.name for c in "/*$?# "):
        raise _fail(
            p,
            "name",
            f"{rig.name!r}: a rig name is part of every key (igbt/<name>/...); use letters, "
            "digits, _ or -, without / * $ ? # or spaces",
        )
    if not rig.arms:
        raise _fail(p, "arms", "no arms; add [arms.leader] and [arms.follower]")
    for name, arm in rig.arms.items():
        key = f"arms.{name}"
        if any(c in name for c in "/*$?# "):
            raise _fail(p, key, "arm names may not contain / * $ ? # or spaces")
        # Single-field ranges are msgspec constraints on the fields (errors from load_rig); these
        # are the ranges that depend on another field.
        two_ticks_ms = 2000.0 / arm.rate_hz
        if arm.deadman_ms < two_ticks_ms:
            raise _fail(
                p,
                f"{key}.deadman_ms",
                f"{arm.deadman_ms} is shorter than two ticks at {key}.rate_hz = "
                f"{arm.rate_hz:g}: it would hold between any two commands; allowed range "
                f"[{two_ticks_ms:g}, 5000] ms",
            )
        if arm.ramp_speed_rad_s > arm.max_speed_rad_s:
            raise _fail(
                p,
                f"{key}.ramp_speed_rad_s",
                f"{arm.ramp_speed_rad_s} is above {key}.max_speed_rad_s = "
                f"{arm.max_speed_rad_s}; allowed range (0, {min(arm.max_speed_rad_s, MAX_RAMP_SPEED_RAD_S):g}]",
            )
        if arm.start_tolerance_rad >= arm.max_ramp_rad:
            raise _fail(
                p,
                f"{key}.start_tolerance_rad",
                f"{arm.start_tolerance_rad} is not below "
                f"{key}.max_ramp_rad = {arm.max_ramp_rad}; allowed range (0, {arm.max_ramp_rad:g})",
            )
        if arm.on_exit == "park" and (arm.park_q_rad is None or len(arm.park_q_rad) != arm.n_joints):
            raise _fail(p, f"{key}.park_q_rad", f"on_exit = 'park' needs {arm.n_joints} park angles")
        for k, (q, j) in enumerate(zip(arm.park_q_rad or [], arm.bus.joints)):
            if not j.min_rad <= q <= j.max_rad:
                raise _fail(
                    p,
                    f"{key}.park_q_rad[{k}]",
                    f"{q} is outside joint {j.name!r}'s limits; allowed "
                    f"range [{j.min_rad:g}, {j.max_rad:g}] rad (its min_rad, max_rad)",
                )
        if arm.urdf is not None and not Path(rig.resolve(arm.urdf)).is_file():
            raise _fail(p, f"{key}.urdf", f"{arm.urdf!r} does not exist (looked in {rig.resolve(arm.urdf)})")
        if arm.sim.world == "urdf_arm" and arm.urdf is None and arm.sim.urdf_arm is None:
            raise _fail(p, f"{key}.sim.world", "'urdf_arm' needs the arm's urdf or [sim.urdf_arm]")
        op = arm.sim.operator.torque_n_m
        if op and len(op) != arm.n_joints:
            raise _fail(p, f"{key}.sim.operator.torque_n_m", f"{len(op)} values for {arm.n_joints} joints")
    if not rig.pairs:
        raise _fail(p, "pairs", "no pairs; add [[pairs]] with leader = ... and follower = ...")
    seen: set[str] = set()
    for i, pair in enumerate(rig.pairs):
        key = f"pairs[{i}]"
        if pair.name in seen:
            raise _fail(p, f"{key}.name", f"{pair.name!r} is used twice; pair names must be unique")
        seen.add(pair.name)
        for field, want in (("leader", "leader"), ("follower", "follower")):
            arm_name = getattr(pair, field)
            if arm_name not in rig.arms:
                raise _fail(p, f"{key}.{field}", f"{arm_name!r} is not an arm; arms: {', '.join(rig.arms)}")
            if rig.arms[arm_name].role != want:
                raise _fail(
                    p, f"{key}.{field}", f"arm {arm_name!r} has role {rig.arms[arm_name].role!r}, expected {want!r}"
                )
        slowest = min(rig.arms[pair.leader].rate_hz, rig.arms[pair.follower].rate_hz)
        if rig.coordinator.stale_ms < 2000.0 / slowest:
            raise _fail(
                p,
                "coordinator.stale_ms",
                f"{rig.coordinator.stale_ms} is shorter than two ticks of pair "
                f"{pair.name!r} (its slower arm runs at {slowest:g} Hz): every state would be stale; allowed "
                f"range [{2000.0 / slowest:g}, 5000] ms",
            )
        n_l, n_f = rig.arms[pair.leader].n_joints, rig.arms[pair.follower].n_joints
        if n_l != n_f:
            raise _fail(
                p,
                key,
                f"leader {pair.leader!r} has {n_l} joints but follower "
                f"{pair.follower!r} has {n_f}; pairs couple joint by joint",
            )
        for field in ("alpha", "beta"):
            v = getattr(pair, field)
            if v is not None and len(v) != n_l:
                raise _fail(p, f"{key}.{field}", f"{len(v)} values for {n_l} joints")
            if v is not None and not all(math.isfinite(x) for x in v):
                raise _fail(p, f"{key}.{field}", f"{v} must be finite")
        for k, b in enumerate(pair.beta or []):
            if not SCALE_MIN <= abs(b) <= SCALE_MAX:
                raise _fail(
                    p,
                    f"{key}.beta[{k}]",
                    f"{b} is outside the allowed range {SCALE_MIN:g} <= |beta| <= "
                    f"{SCALE_MAX:g} (the wire's bound, agents/messages.py)",
                )
        if pair.feedforward and rig.arms[pair.follower].urdf is None:
            raise _fail(
                p,
                f"{key}.feedforward",
                f"needs the follower {pair.follower!r} to have a urdf (or set feedforward = false)",
            )
    for name, cam in rig.cameras.items():
        key = f"cameras.{name}"
        if any(c in name for c in "/*$?# ."):
            raise _fail(p, key, "camera names may not contain / * $ ? # . or spaces")
        unknown = [a for a in cam.arms if a not in rig.arms]
        if unknown:
            raise _fail(p, f"{key}.arms", f"{unknown} are not arms; arms: {', '.join(rig.arms)}")
        for field in ("eye_m", "target_m"):
            if len(getattr(cam, field)) != 3:
                raise _fail(p, f"{key}.{field}", "needs 3 values (x, y, z in metres)")
        if cam.kind == "synthetic" and cam.eye_m == cam.target_m:
            raise _fail(
                p,
                f"{key}.target_m",
                f"{cam.target_m} is where the camera sits (eye_m); the camera must look at another point",
            )
    used = [a for pair in rig.pairs for a in (pair.leader, pair.follower)]
    dup = sorted({a for a in used if used.count(a) > 1})
    if dup:
        raise _fail(p, "pairs", f"arms {dup} are in more than one pair")
    return check_rig(rig)  # motor models, URDF joints, emulator sizes (below)


# -- checks that look outside the file: the motor table and the URDFs --------------------------
def _where(rig: RigConfig) -> str:
    return rig.path or f"rig {rig.name!r}"


def check_models(rig: RigConfig) -> None:
    """Every joint's ``model`` is a key of the motor table (agents/dynamixel/table.py)."""
    for arm_name, arm in rig.arms.items():
        for k, j in enumerate(arm.bus.joints):
            if j.model not in MODELS and j.model.upper() not in MODELS:
                raise ConfigError(
                    f"{_where(rig)}: arms.{arm_name}.bus.joints[{k}].model: {j.model!r} is not a known "
                    f"Dynamixel model; valid models: {', '.join(MODELS)} (add a new one to "
                    "agents/dynamixel/table.py)"
                )


def check_urdf_joints(rig: RigConfig) -> None:
    """Every bus joint of an arm with a URDF (its own, or ``sim.urdf_arm``'s world) is a URDF joint."""
    for arm_name, arm in rig.arms.items():
        if arm.urdf is None:
            continue
        urdf_path = rig.resolve(arm.urdf)
        names = urdf_joint_names(urdf_path)
        for k, j in enumerate(arm.bus.joints):
            if j.name not in names:
                raise ConfigError(
                    f"{_where(rig)}: arms.{arm_name}.bus.joints[{k}].name: {j.name!r} is not a joint of "
                    f"{arm.urdf}; its joints are {', '.join(names)} (rename the joint, or point "
                    f"arms.{arm_name}.urdf at the arm's URDF)"
                )


def check_sim_sizes(rig: RigConfig) -> None:
    """Per-joint lists of an emulated URDF world fit its URDF (q0, armature, friction)."""
    for arm_name, arm in rig.arms.items():
        ua = arm.sim.urdf_arm
        if arm.sim.world != "urdf_arm" or ua is None or arm.urdf is None:
            continue
        n = len(urdf_joint_names(rig.resolve(arm.urdf)))
        key = f"arms.{arm_name}.sim.urdf_arm"
        lists = {
            "q0_rad": ua.q0_rad,
            "armature_kg_m2": ua.armature_kg_m2,
            "friction.viscous_n_m_s_per_rad": ua.friction.viscous_n_m_s_per_rad,
            "friction.coulomb_n_m": ua.friction.coulomb_n_m,
        }
        for field, value in lists.items():
            if isinstance(value, list) and len(value) != n:
                raise ConfigError(
                    f"{_where(rig)}: {key}.{field}: {len(value)} values {value} but {arm.urdf} has {n} "
                    "movable joints; give one number for all joints or exactly one per URDF joint"
                )


def check_sim_values(rig: RigConfig) -> None:
    """The emulated URDF world's per-joint numbers are finite, inertias and friction >= 0 (the
    world would refuse them only when an emulator starts)."""
    for arm_name, arm in rig.arms.items():
        ua = arm.sim.urdf_arm
        if ua is None:
            continue
        key = f"arms.{arm_name}.sim.urdf_arm"
        lists = {
            "armature_kg_m2": (ua.armature_kg_m2, 0.0),
            "friction.viscous_n_m_s_per_rad": (ua.friction.viscous_n_m_s_per_rad, 0.0),
            "friction.coulomb_n_m": (ua.friction.coulomb_n_m, 0.0),
            "q0_rad": (ua.q0_rad or [], None),
        }
        for field, (value, low) in lists.items():
            for k, v in enumerate(value if isinstance(value, list) else [value]):
                if not math.isfinite(v) or (low is not None and v < low):
                    at = f"{key}.{field}" + (f"[{k}]" if isinstance(value, list) else "")
                    allowed = "a finite number >= 0" if low is not None else "a finite angle in radians"
                    raise ConfigError(f"{_where(rig)}: {at}: {v} is not allowed; it must be {allowed}")


def check_rig(rig: RigConfig) -> RigConfig:
    """The checks that look outside the file: motor table, URDF joints, emulated world sizes and values."""
    check_models(rig)
    check_urdf_joints(rig)
    check_sim_sizes(rig)
    check_sim_values(rig)
    return rig


def load_rig(path: str | Path) -> RigConfig:
    """Read, decode and validate a rig config; every error names the file and key."""
    path = Path(path)
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(
            f"config {path} does not exist; shipped rigs: "
            f"{', '.join(resources.shipped_rigs()) or 'none'} (a command's --config also takes a name)"
        ) from None
    try:
        raw = msgspec.toml.decode(text)
    except msgspec.DecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    # Arms and cameras are decoded one by one so that an error names the table (msgspec says
    # `$.arms[...]`); a value out of its range gets the value and the allowed range.
    for table_key, struct in (("arms", ArmConfig), ("cameras", CameraConfig)):
        tables = raw.get(table_key) if isinstance(raw, dict) else None
        if not isinstance(tables, dict):
            continue
        decoded = {}
        for name, table in tables.items():
            if table_key == "arms":
                check_joint_limits_given(str(path), name, table)
            try:
                decoded[name] = msgspec.convert(table, struct)
            except msgspec.ValidationError as exc:
                raise ConfigError(
                    f"{path}: {describe_decode_error(exc, f'$.{table_key}.{name}', struct, table)}"
                ) from None
        raw = {**raw, table_key: decoded}
    try:
        rig = msgspec.convert(raw, RigConfig)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{path}: {describe_decode_error(exc, '$', RigConfig, raw)}") from None
    return validate(msgspec.structs.replace(rig, path=str(path.resolve())))


def shipped_config(rig_name: str) -> Path:
    """``configs/<rig>.toml`` of the checkout or installed package (agents/resources.py)."""
    return resources.shipped_config(rig_name)
