"""Record one arm's joint offsets and directions (and optionally its range of motion).

On a real arm (interactive): the torque goes off, you move the arm to the known pose
(--pose zero: the URDF's zero pose, the makers' "L"; --pose rest: the arm's
park_q_rad) and press Enter; then you move each joint a little in its positive
direction (right-hand rule about the joint axis of the URDF; docs/rigs.md lists
them per rig) and press Enter. With --range you then move every joint through its
whole range. With --sim the arm's emulator is built in this process and the same
steps are scripted (the world is put in the pose and each joint is pushed).

The result goes to <config dir>/<config stem>.calibration/<arm>.toml (or --out);
agents on real hardware refuse to start without it, or when it no longer matches
the arm's joints (see agents/calibration.py for the file and the wrap rule).

Example:  igbt calibrate --config configs/koch.toml --arm follower --pose zero --range
"""

from __future__ import annotations

import argparse
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import msgspec
import numpy as np

from agents import cli_types
from agents.calibration import (
    ArmCalibration,
    JointCalibration,
    PoseName,
    bus_hash,
    calibration_path,
    now_utc,
    offsets_from_pose,
    pose_q,
    save_calibration,
    wrap_rad,
)
from agents.config import RigConfig, load_rig
from agents.dynamixel.bus import DynamixelBus
from agents.errors import IgbtError

if TYPE_CHECKING:
    from agents.sim.emulator import Emulator

MIN_MOVE_RAD = 0.05
"""A direction probe must move the joint at least this much (about 3 degrees)."""


class CalibrateOptions(msgspec.Struct, frozen=True, kw_only=True):
    config: str
    arm: str
    pose: PoseName = "zero"
    range: bool = False
    sim: bool = False
    port: str | None = None
    out: str | None = None


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        required=True,
        type=cli_types.rig_config,
        help="rig config file, or a shipped rig's name (e.g. koch)",
    )
    p.add_argument("--arm", required=True, help="which arm to calibrate")
    p.add_argument(
        "--pose",
        choices=("zero", "rest"),
        default="zero",
        help="the known pose: zero (URDF zero) or rest (the arm's park_q_rad)",
    )
    p.add_argument("--range", action="store_true", help="also record each joint's range of motion")
    p.add_argument("--sim", action="store_true", help="scripted, on the arm's emulator (no hardware)")
    p.add_argument("--port", help="serial device instead of the config's")
    p.add_argument("--out", help="write the file here instead of beside the config")


def run(args: argparse.Namespace) -> int:
    return main(
        CalibrateOptions(
            config=args.config,
            arm=args.arm,
            pose=args.pose,
            range=args.range,
            sim=args.sim,
            port=args.port,
            out=args.out,
        )
    )


def _raw_bus(rig: RigConfig, arm_name: str, port: str) -> DynamixelBus:
    """The arm's bus with offset 0 and sign +1 on every joint: it reports motor angles."""
    bus_cfg = rig.arm(arm_name).bus
    joints = tuple(msgspec.structs.replace(j, offset_rad=0.0, sign=1) for j in bus_cfg.joints)
    return DynamixelBus(msgspec.structs.replace(bus_cfg, port=port, joints=joints))


def _result(
    rig: RigConfig,
    arm_name: str,
    bus: DynamixelBus,
    pose: PoseName,
    q_pose: np.ndarray,
    m_pose: np.ndarray,
    sign: np.ndarray,
    method: str,
    rng: tuple[np.ndarray, np.ndarray] | None,
) -> ArmCalibration:
    arm = rig.arm(arm_name)
    offset = offsets_from_pose(m_pose, sign, q_pose)
    joints = []
    for k, j in enumerate(arm.bus.joints):
        model = bus.models[k]
        lo = hi = None
        if rng is not None:  # motor angles -> joint angles with the new offset and sign
            a, b = (float(wrap_rad(sign[k] * (x[k] - offset[k]))) for x in rng)  # one-turn readings
            lo, hi = min(a, b), max(a, b)
        joints.append(
            JointCalibration(
                name=j.name,
                dxl_id=j.dxl_id,
                model=model.name,
                model_number=model.model_number,
                firmware=int(bus.firmware[k]),
                offset_rad=float(offset[k]),
                offset_ticks=round(offset[k] / model.radians_per_tick),
                sign=int(sign[k]),
                homing_offset_raw=int(bus._read_reg(k, "homing_offset")),
                drive_mode=int(bus._read_reg(k, "drive_mode")),
                range_min_rad=lo,
                range_max_rad=hi,
            )
        )
    return ArmCalibration(
        rig=rig.name,
        arm=arm_name,
        created_utc=now_utc(),
        bus_hash=bus_hash(arm),
        pose=pose,
        pose_q_rad=[float(x) for x in q_pose],
        method=method,
        joints=joints,
    )


def interactive_calibration(
    rig: RigConfig,
    arm_name: str,
    port: str,
    pose: PoseName,
    want_range: bool,
    ask: Callable[[str], str] = input,
    say: Callable[[str], None] = print,
) -> ArmCalibration:
    """The procedure on a real arm: the operator moves it, this reads it (torque off throughout)."""
    q_pose = pose_q(rig, arm_name, pose)
    names = rig.arm(arm_name).joint_names
    bus = _raw_bus(rig, arm_name, port)
    bus.connect()
    try:
        bus.disable_torque()
        say(f"Torque is OFF on every joint of {arm_name!r}: support the arm so it cannot fall.")
        angles = ", ".join(f"{n}={q:+.2f}" for n, q in zip(names, q_pose))
        ask(f"Move the arm to the {pose} pose ({angles} rad) and hold it there; press Enter. ")
        m_pose = bus.read().q_rad
        sign = np.ones(len(names))
        for k, name in enumerate(names):
            for _attempt in range(3):
                ask(f"Move {name} about 10-20 degrees in its POSITIVE direction, hold it, press Enter. ")
                moved = bus.read().q_rad[k] - m_pose[k]
                if abs(moved) >= MIN_MOVE_RAD:
                    sign[k] = 1.0 if moved > 0 else -1.0
                    break
                say(f"  {name} moved only {np.degrees(moved):+.1f} degrees; move it further.")
            else:
                raise IgbtError(
                    f"joint {name!r} (ID {bus.ids[k]}) did not move by {np.degrees(MIN_MOVE_RAD):.0f} "
                    "degrees in three tries: check that it turns freely and that its ID is right "
                    f"(`igbt scan --port {port}`)"
                )
            ask(f"Put {name} back in the {pose} pose; press Enter. ")
        rng = _record_range(bus, ask, say) if want_range else None
        return _result(rig, arm_name, bus, pose, q_pose, m_pose, sign, "interactive", rng)
    finally:
        bus.close(torque_off=True)


def _record_range(bus: DynamixelBus, ask, say) -> tuple[np.ndarray, np.ndarray]:
    lo = hi = bus.read().q_rad
    done = threading.Event()
    err: list[BaseException] = []

    def sample() -> None:
        nonlocal lo, hi
        try:
            while not done.wait(0.02):
                q = bus.read().q_rad
                lo, hi = np.minimum(lo, q), np.maximum(hi, q)
        except BaseException as exc:  # noqa: BLE001 - reported below
            err.append(exc)

    t = threading.Thread(target=sample, daemon=True)
    t.start()
    ask("Move every joint slowly through its whole range (stop short of hard stops); press Enter when done. ")
    done.set()
    t.join(2.0)
    if err:
        raise err[0]
    say("  range (motor rad): " + ", ".join(f"[{a:+.2f}, {b:+.2f}]" for a, b in zip(lo, hi)))
    return lo, hi


@runtime_checkable
class _Posable(Protocol):
    """A world the script can put in a pose (SingleLinkWorld, UrdfArmWorld)."""

    @property
    def q_rad(self) -> np.ndarray: ...

    def reset(self, q_rad: np.ndarray) -> None: ...


@runtime_checkable
class _JointLimited(Protocol):
    """A world with joint limits of its own (UrdfArmWorld: the URDF's)."""

    lower_limit_rad: np.ndarray
    upper_limit_rad: np.ndarray


def scripted_calibration(
    rig: RigConfig,
    arm_name: str,
    pose: PoseName,
    want_range: bool,
    *,
    emulator: Emulator | None = None,
    world_q_rad: np.ndarray | None = None,
    step_rad: float = 0.1,
) -> ArmCalibration:
    """The same procedure on the arm's emulator (manual clock): the script puts the world in the
    pose and turns each joint by ``step_rad``, as the operator's hands would.

    ``world_q_rad`` is where the emulated joints really are while the procedure believes the
    arm is in ``pose`` (tests use it to stand for a horn mounted off by some angle).
    """
    from agents.sim.from_config import build_emulator

    q_pose = pose_q(rig, arm_name, pose)
    emu = emulator if emulator is not None else build_emulator(rig, arm_name, clock="manual")
    own = emulator is None
    world = emu.world
    if not isinstance(world, _Posable):
        raise IgbtError(f"the emulated world of arm {arm_name!r} ({type(world).__name__}) cannot be put in a pose")
    if own:
        emu.start()
    at = q_pose if world_q_rad is None else np.asarray(world_q_rad, dtype=float)
    ids = [j.dxl_id for j in rig.arm(arm_name).bus.joints]
    bus = _raw_bus(rig, arm_name, emu.port_path)
    try:
        bus.connect()
        bus.disable_torque()
        joint_of = [emu.physics.joint[emu._index(i)] for i in ids]

        def put(q: np.ndarray) -> None:
            with emu._lock:
                world_q = np.array(world.q_rad)
                for k, jw in enumerate(joint_of):
                    world_q[jw] = q[k]
                world.reset(world_q)

        put(at)
        m_pose = bus.read().q_rad
        sign = np.ones(len(ids))
        for k in range(len(ids)):  # the script's hand turns one joint a little in its positive direction
            q = at.copy()
            q[k] += step_rad
            put(q)
            moved = bus.read().q_rad[k] - m_pose[k]
            sign[k] = 1.0 if moved > 0 else -1.0
        rng = None
        if want_range:
            joints = rig.arm(arm_name).bus.joints
            lo_q = np.array([j.min_rad for j in joints])
            hi_q = np.array([j.max_rad for j in joints])
            if isinstance(world, _JointLimited):  # a URDF world: its own limits where tighter
                lo_q = np.maximum(lo_q, [world.lower_limit_rad[jw] for jw in joint_of])
                hi_q = np.minimum(hi_q, [world.upper_limit_rad[jw] for jw in joint_of])
            put(lo_q + (at - q_pose))
            a = bus.read().q_rad
            put(hi_q + (at - q_pose))
            b = bus.read().q_rad
            rng = (a, b)
        put(at)
        return _result(rig, arm_name, bus, pose, q_pose, m_pose, sign, "scripted", rng)
    finally:
        bus.close(torque_off=True)
        if own:
            emu.stop()


def main(opts: CalibrateOptions, ask: Callable[[str], str] = input, say: Callable[[str], None] = print) -> int:
    rig = load_rig(opts.config)
    arm = rig.arm(opts.arm)
    if opts.sim:
        cal = scripted_calibration(rig, opts.arm, opts.pose, opts.range)
    else:
        cal = interactive_calibration(rig, opts.arm, opts.port or arm.bus.port, opts.pose, opts.range, ask, say)
    path = save_calibration(Path(opts.out) if opts.out else calibration_path(rig, opts.arm), cal)
    for j in cal.joints:
        extra = "" if j.range_min_rad is None else f", range [{j.range_min_rad:+.3f}, {j.range_max_rad:+.3f}] rad"
        say(
            f"  {j.name:>14} (ID {j.dxl_id}, {j.model}): offset {j.offset_rad:+.4f} rad "
            f"({j.offset_ticks:+d} ticks), sign {j.sign:+d}{extra}"
        )
    say(
        f"[calibrate] wrote {path}"
        + (" (emulated arms do not need it: agents on --sim or a pty use offsets 0)" if opts.sim else "")
    )
    return 0
