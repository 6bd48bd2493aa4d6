"""Joint calibration of one arm: each joint's offset and direction, saved beside the rig config.

A joint angle is ``q = sign * (motor_rad - offset_rad)`` (see
:class:`agents.dynamixel.config.JointConfig`), ``motor_rad`` the servo's own angle
(0 at tick 2048). Calibrating puts the arm in a known pose ``q_pose`` (``zero``:
the URDF's zero pose, ``rest``: the arm's ``park_q_rad``), reads ``motor_rad`` and
moves each joint a little in its positive direction to find ``sign``; then
``offset_rad = motor_rad - sign * q_pose``, wrapped to one turn ``[-pi, pi)``.

File: ``<config dir>/<config stem>.calibration/<arm>.toml`` (e.g.
``configs/koch.calibration/follower.toml``), one per arm, with the model, model
number, ID and firmware of every joint, the offsets and signs, the Homing
Offset and Drive Mode registers as found, the optional range of motion, a UTC
timestamp and ``bus_hash``: a hash of the arm's joint names, IDs and models (not
its port or baud rate, which may change without moving a horn).

Power cycles and multi-turn wrap. The offsets are stored modulo one turn. At
every start :func:`calibrated_bus_config` reads the present motor angles (which
after a power cycle are back in the first turn, and in extended / current-based
position mode may be several turns away after a session) and picks, per joint,
the whole number of turns that puts the joint inside its limits (nearest their
middle). The Homing Offset register is never written by igbt-teleop: the offset
lives in this file only, so a tool that writes Homing Offset (or flips Drive
Mode's reverse bit) changes what the motor reports, and the start-up check
then calls the calibration stale instead of silently using wrong angles.

Emulated arms need no file: an agent started with ``--sim`` or on a pty (a port
whose device is under ``/dev/pts/``, which is how ``igbt emulate`` serves a bus)
uses the config's offsets, which the emulator requires to be 0 with sign +1.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np
import numpy.typing as npt

from agents import resources
from agents.config import ArmConfig, RigConfig
from agents.dynamixel.config import BusConfig, JointConfig
from agents.dynamixel.table import get_model
from agents.errors import ConfigError

CALIBRATION_VERSION = 1
PoseName = Literal["zero", "rest"]
_TWO_PI = 2.0 * math.pi


class JointCalibration(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True, omit_defaults=True):
    name: str
    dxl_id: int
    model: str
    model_number: int
    firmware: int
    offset_rad: float
    """Motor angle (0 at the model's zero tick) at which the joint reads 0, in [-pi, pi)."""
    offset_ticks: int
    """The same offset in position ticks (for people comparing with Dynamixel Wizard)."""
    sign: int
    homing_offset_raw: int = 0
    """Homing Offset (address 20) as found; igbt never writes it (see the module docstring)."""
    drive_mode: int = 0
    """Drive Mode (address 10) as found; bit 0 reverses the motor."""
    range_min_rad: float | None = None
    range_max_rad: float | None = None
    """Range of motion seen during calibration (joint angles), when recorded."""


class ArmCalibration(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    version: int = CALIBRATION_VERSION
    rig: str
    arm: str
    created_utc: str
    bus_hash: str
    pose: PoseName
    pose_q_rad: list[float]
    method: str
    """"interactive" (a real arm moved by hand) or "scripted" (an emulated arm)."""
    joints: list[JointCalibration]


# -- where and what -------------------------------------------------------------------------
def calibration_path(rig: RigConfig, arm_name: str) -> Path:
    """``<config dir>/<config stem>.calibration/<arm>.toml``; for a shipped rig of an installed
    wheel (whose config sits in site-packages) ``<user data dir>/<stem>.calibration/<arm>.toml``
    (agents/resources.py: ``~/.config/igbt-teleop`` unless ``$IGBT_TELEOP_HOME`` is set)."""
    cfg = Path(rig.path) if rig.path else Path.cwd() / f"{rig.name}.toml"
    folder = resources.user_data_dir() if resources.is_installed_data(cfg) else cfg.parent
    return folder / f"{cfg.stem}.calibration" / f"{arm_name}.toml"


def bus_hash(arm: ArmConfig) -> str:
    """Hash of what a calibration depends on: joint count, order, names, IDs and models."""
    ident = [[j.name, j.dxl_id, get_model(j.model).name] for j in arm.bus.joints]
    return "sha256:" + hashlib.sha256(json.dumps(ident, separators=(",", ":")).encode()).hexdigest()[:16]


def is_emulated_port(port: str) -> bool:
    """True for a pseudo-terminal (an emulated bus from ``igbt emulate`` or ``agent --sim``)."""
    from agents.dynamixel.port import is_pty

    return is_pty(port) or os.path.realpath(port).startswith("/dev/pts/")


def command_for(rig: RigConfig, arm_name: str) -> str:
    return f"igbt calibrate --config {rig.path or rig.name + '.toml'} --arm {arm_name}"


def pose_q(rig: RigConfig, arm_name: str, pose: PoseName) -> np.ndarray:
    arm = rig.arm(arm_name)
    if pose == "zero":
        return np.zeros(arm.n_joints)
    if arm.park_q_rad is None or len(arm.park_q_rad) != arm.n_joints:
        raise ConfigError(
            f"{rig.path}: arms.{arm_name}.park_q_rad: --pose rest needs the rest pose's "
            f"{arm.n_joints} joint angles there (or use --pose zero)"
        )
    return np.asarray(arm.park_q_rad, dtype=float)


# -- the arithmetic ---------------------------------------------------------------------------
def wrap_rad(x: np.ndarray | float) -> np.ndarray:
    """Angles wrapped to [-pi, pi)."""
    return (np.asarray(x, dtype=float) + math.pi) % _TWO_PI - math.pi


def offsets_from_pose(motor_rad: np.ndarray, sign: np.ndarray, q_pose_rad: np.ndarray) -> np.ndarray:
    """``offset = motor - sign * q_pose`` modulo one turn."""
    return wrap_rad(np.asarray(motor_rad) - np.asarray(sign) * np.asarray(q_pose_rad))


def unwrap_offsets(
    offset_rad: npt.ArrayLike,
    sign: npt.ArrayLike,
    motor_rad: npt.ArrayLike,
    min_rad: npt.ArrayLike,
    max_rad: npt.ArrayLike,
) -> np.ndarray:
    """Per joint, ``offset + 2 pi k`` for the turn count k that puts the present angle inside the
    limits (nearest their middle). ``motor_rad`` may be any number of turns away."""
    offset_rad, sign, motor_rad = (np.asarray(a, dtype=float) for a in (offset_rad, sign, motor_rad))
    mid = 0.5 * (np.asarray(min_rad, dtype=float) + np.asarray(max_rad, dtype=float))
    k0 = np.rint((motor_rad - offset_rad - sign * mid) / _TWO_PI)
    best = offset_rad + _TWO_PI * k0
    best_cost = np.full(offset_rad.shape, np.inf)
    for dk in (-1.0, 0.0, 1.0):
        cand = offset_rad + _TWO_PI * (k0 + dk)
        q = sign * (motor_rad - cand)
        outside = np.maximum(np.asarray(min_rad) - q, 0.0) + np.maximum(q - np.asarray(max_rad), 0.0)
        cost = outside * 1e3 + np.abs(q - mid)
        better = cost < best_cost
        best = np.where(better, cand, best)
        best_cost = np.where(better, cost, best_cost)
    return best


# -- files ------------------------------------------------------------------------------------
def save_calibration(path: Path, cal: ArmCalibration) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        f"# Calibration of arm {cal.arm!r} of rig {cal.rig!r}, written by `igbt calibrate`.\n"
        "# q = sign * (motor_rad - offset_rad); offsets are modulo one turn (see agents/calibration.py).\n"
    )
    tmp = path.with_suffix(".toml.tmp")
    tmp.write_bytes(header.encode() + msgspec.toml.encode(cal))
    os.replace(tmp, path)  # never a half-written file
    return path


def load_calibration(path: Path) -> ArmCalibration:
    try:
        return msgspec.toml.decode(path.read_bytes(), type=ArmCalibration)
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise ConfigError(f"{path}: not a valid calibration file ({exc}); run the calibration again") from None


def check_calibration(rig: RigConfig, arm_name: str) -> np.ndarray:
    """The arm's offsets (modulo one turn) from its calibration file.

    Raises ConfigError naming the command to run when the file is missing, unreadable
    or stale (joint count, names, IDs or models changed since it was written).
    """
    return np.array([j.offset_rad for j in _checked(rig, arm_name).joints])


def _checked(rig: RigConfig, arm_name: str) -> ArmCalibration:
    arm = rig.arm(arm_name)
    path = calibration_path(rig, arm_name)
    run = command_for(rig, arm_name)
    if not path.is_file():
        raise ConfigError(
            f"arm {arm_name!r} of rig {rig.name!r} is not calibrated: {path} does not exist; "
            f"run `{run}` with the arm powered (emulated arms need none: use --sim)"
        )
    cal = load_calibration(path)
    if cal.version != CALIBRATION_VERSION:
        raise ConfigError(
            f"{path} has calibration version {cal.version}, this program reads {CALIBRATION_VERSION}; run `{run}` again"
        )
    if cal.bus_hash != bus_hash(arm) or len(cal.joints) != arm.n_joints:
        was = ", ".join(f"{j.name}:{j.dxl_id}:{j.model}" for j in cal.joints)
        now = ", ".join(f"{j.name}:{j.dxl_id}:{get_model(j.model).name}" for j in arm.bus.joints)
        raise ConfigError(
            f"{path} is stale: it was made for joints [{was}] but arms.{arm_name}.bus now has "
            f"[{now}]; run `{run}` again"
        )
    return cal


def calibrated_joints(rig: RigConfig, arm_name: str, cal: ArmCalibration) -> tuple[JointConfig, ...]:
    """The bus joints with the calibration's (wrapped) offsets and signs."""
    by_name = {j.name: j for j in cal.joints}
    return tuple(
        msgspec.structs.replace(j, offset_rad=by_name[j.name].offset_rad, sign=by_name[j.name].sign)
        for j in rig.arm(arm_name).bus.joints
    )


def calibrated_bus_config(rig: RigConfig, arm_name: str, bus: BusConfig, *, emulated: bool | None = None) -> BusConfig:
    """The bus config an agent should open: calibrated and unwrapped on real hardware.

    ``emulated`` True (agent --sim), or None and the port is a pty: ``bus`` unchanged (no file
    needed). False forces the hardware path (tests run it against an emulator). Otherwise the
    calibration must exist and match the config (:func:`check_calibration`); the motors are
    probed once (torque untouched) to compare Homing Offset / Drive Mode with the file and to
    pick each joint's turn (:func:`unwrap_offsets`).
    """
    if emulated or (emulated is None and is_emulated_port(bus.port)):
        return bus
    from agents.dynamixel.bus import DynamixelBus  # only on real hardware

    cal = _checked(rig, arm_name)
    path = calibration_path(rig, arm_name)
    raw = tuple(msgspec.structs.replace(j, offset_rad=0.0, sign=1) for j in bus.joints)
    probe = DynamixelBus(msgspec.structs.replace(bus, joints=raw))
    probe.connect()
    try:
        motor_rad = probe.read().q_rad
        found = [(probe._read_reg(k, "homing_offset"), probe._read_reg(k, "drive_mode")) for k in range(probe.n)]
    finally:
        probe.close(torque_off=False)
    for j, (homing, drive) in zip(cal.joints, found):
        if homing != j.homing_offset_raw or (drive & 1) != (j.drive_mode & 1):
            raise ConfigError(
                f"{path} is stale for joint {j.name!r} (ID {j.dxl_id}): its Homing Offset is {homing} and Drive "
                f"Mode {drive} now, {j.homing_offset_raw} and {j.drive_mode} when calibrated (another tool wrote "
                f"them); run `{command_for(rig, arm_name)}` again"
            )
    joints = calibrated_joints(rig, arm_name, cal)
    offsets = unwrap_offsets(
        [j.offset_rad for j in joints],
        [j.sign for j in joints],
        motor_rad,
        [j.min_rad for j in joints],
        [j.max_rad for j in joints],
    )
    return msgspec.structs.replace(
        bus, joints=tuple(msgspec.structs.replace(j, offset_rad=float(o)) for j, o in zip(joints, offsets))
    )


def now_utc() -> str:
    return _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")
