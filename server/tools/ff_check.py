"""Hands off under IGBT: does the follower hold still, and how big is the gate, with and without
gravity feedforward? Prints a table per rig (the figures in docs/rigs.md come from here).

Both arms of a rig's first pair are emulated in this process with a manual clock, so the
figures do not depend on the machine's load: each emulator is opened through the real
dynamixel-sdk by the real bus driver, and a lockstep loop at the follower's rate does what
the agents and the coordinator do (read both buses, compute the IGBT commands with
server.control.laws and the gravity model of server.gravity, write both buses, advance the
physics by one period). Zenoh, the processes and the agents' safety shaping are left out.

Per pose: both worlds start at the pose at rest, the loop runs ``settle_s`` and then measures
``measure_s``: the follower's drift (largest change of any joint), the median gate per joint
and the feedforward current.

Joints without current sensing (XL430-W250) run in position mode; their measured "current"
is Present Load times the stall current, and a leader's gate on such a joint is applied as a
Goal PWM of gate / stall current of the PWM limit (the scheme the agent uses for them).

Example:  python -m server.tools.ff_check --rig openmanipulator_x
"""

from __future__ import annotations

import argparse
import sys
from typing import Protocol, runtime_checkable

import msgspec
import numpy as np

from agents.config import RigConfig, load_rig, shipped_config
from agents.dynamixel.bus import DynamixelBus
from agents.dynamixel.modes import mode_for
from agents.dynamixel.table import get_model
from agents.errors import ConfigError
from agents.sim.from_config import build_emulator
from server.control.laws import FOLLOWER_SERVO, ArmReading, ControlMode, CouplingParams, compute_commands
from server.gravity import GravityModel, default_alpha, full_current_limit_a

POSES: dict[str, list[list[float]]] = {
    "openmanipulator_x": [
        [0.0, -0.05, -1.40, 0.05, 0.0],
        [0.6, -0.30, -0.90, 0.50, 0.0],
        [-0.9, 0.20, -1.20, 0.30, 0.0],
        [0.9, 0.30, -1.10, 0.40, 0.0],
    ],
    "koch": [
        [0.0, 0.0, 1.57, 0.0, 0.0, 0.0],
        [0.5, 0.2, 1.2, -0.3, 0.0, 0.0],
        [0.9, -0.3, 1.0, 0.3, 0.0, 0.0],
        [-0.7, -0.3, 1.2, 0.4, 0.0, 0.0],
    ],
    # Clear of the emulated box: leaning out over it (shoulder > 0) the arm comes to rest on it.
    "aloha": [
        [0.0, -0.16, -1.40, 0.0, 0.0, 0.0, 0.0],
        [0.5, -0.30, -1.00, 0.0, 0.50, 0.0, 0.0],
        [-0.5, -0.50, -0.70, 0.0, 0.60, 0.0, 0.0],
        [0.0, -0.60, -0.40, 0.0, 0.30, 0.0, 0.0],
    ],
}


class PoseResult(msgspec.Struct, frozen=True):
    pose_rad: list[float]
    feedforward: bool
    drift_rad: float
    gate_a: list[float]
    feedforward_a: list[float]
    follower_current_a: list[float]


@runtime_checkable
class _Resettable(Protocol):
    """A world that can be placed at a pose (both shipped worlds can; the World protocol does not say so)."""

    def reset(self, q_rad: np.ndarray) -> None: ...


class _Arm:
    """One emulated arm and its bus, with per-joint modes for motors without current sensing."""

    def __init__(self, rig: RigConfig, name: str) -> None:
        self.name = name
        self.cfg = rig.arm(name)
        self.emu = build_emulator(rig, name, clock="manual").start()
        self.bus = DynamixelBus(msgspec.structs.replace(self.cfg.bus, port=self.emu.port_path))
        self.bus.connect()
        self.models = [get_model(j.model) for j in self.cfg.bus.joints]
        self.has_current = np.array([m.measures_current for m in self.models])
        self.servos = [j.servos for j in self.cfg.bus.joints]
        self.stall_a = np.array([m.stall_current_a for m in self.models]) * np.array(self.servos, dtype=float)
        modes = [mode_for(FOLLOWER_SERVO, bool(c)) for c in self.has_current]
        self.bus.set_operating_mode(modes)
        self.ids = [j.dxl_id for j in self.cfg.bus.joints]

    def place(self, q: np.ndarray) -> None:
        world = self.emu.world
        if not isinstance(world, _Resettable):
            raise TypeError(f"the world of arm {self.name!r} ({type(world).__name__}) cannot be placed at a pose")
        with self.emu._lock:
            world.reset(q)
        self.bus.write(q_rad=q)

    def read(self) -> ArmReading:
        js = self.bus.read()
        current = np.where(self.has_current, js.current_a, js.load_percent / 100.0 * self.stall_a)
        return ArmReading(js.q_rad, js.dq_rad_s, np.nan_to_num(current))

    def write(self, q: np.ndarray, current_a: np.ndarray) -> None:
        i = np.where(self.has_current, current_a, np.nan)
        pwm = np.where(self.has_current, np.nan, np.clip(current_a / self.stall_a, 0.0, 1.0) * self.bus.pwm_limit_frac)
        kwargs = {"q_rad": q, "pwm_frac": pwm if (~self.has_current).any() else None}
        if self.has_current.any():
            kwargs["current_a"] = i
        self.bus.write(**kwargs)

    def close(self) -> None:
        self.bus.close()
        self.emu.stop()


def check_rig(
    rig: RigConfig,
    poses: list[list[float]],
    *,
    settle_s: float = 2.0,
    measure_s: float = 2.0,
    rate_hz: float | None = None,
) -> list[PoseResult]:
    pair = rig.pairs[0]
    lead, foll = _Arm(rig, pair.leader), _Arm(rig, pair.follower)
    try:
        l_models = [j.model for j in lead.cfg.bus.joints]
        f_models = [j.model for j in foll.cfg.bus.joints]
        n = len(l_models)
        params = CouplingParams(
            np.array(
                pair.alpha if pair.alpha is not None else default_alpha(l_models, f_models, lead.servos, foll.servos)
            ),
            np.array(pair.beta if pair.beta is not None else [1.0] * n),
            np.where(lead.has_current, full_current_limit_a(l_models, lead.servos), lead.stall_a),
            np.where(foll.has_current, full_current_limit_a(f_models, foll.servos), foll.stall_a),
        )
        if foll.cfg.urdf is None:
            raise ConfigError(f"{rig.path}: the follower {pair.follower!r} has no URDF to compute the feedforward from")
        gravity = GravityModel(
            rig.resolve(foll.cfg.urdf), foll.cfg.joint_names, f_models, rig.coordinator.max_feedforward_a
        )
        rate = rate_hz or foll.cfg.rate_hz
        dt = 1.0 / rate
        out = []
        for pose in poses:
            for ff_on in (True, False):
                q = np.asarray(pose, dtype=float)
                lead.place(q / params.beta)
                foll.place(q)
                q_start, gates, ffs, cur = None, [], [], []
                for k in range(int((settle_s + measure_s) * rate)):
                    ls, fs = lead.read(), foll.read()
                    ff = gravity.current_a(fs.q_rad) if ff_on else np.zeros(n)
                    l_cmd, f_cmd = compute_commands(ControlMode.IGBT, ls, fs, params, ff)
                    lead.write(l_cmd.goal_position_rad, l_cmd.goal_current_a)
                    foll.write(f_cmd.goal_position_rad, f_cmd.goal_current_a)
                    lead.emu.advance(dt)
                    foll.emu.advance(dt)
                    if k * dt >= settle_s:
                        if q_start is None:
                            q_start = np.array(foll.emu.world.q_rad)
                        gates.append(np.abs(params.alpha * (fs.current_a - ff)))
                        ffs.append(ff)
                        cur.append(fs.current_a)
                drift = float(np.abs(np.asarray(foll.emu.world.q_rad) - q_start).max())
                out.append(
                    PoseResult(
                        pose_rad=list(pose),
                        feedforward=ff_on,
                        drift_rad=round(drift, 4),
                        gate_a=np.round(np.median(gates, axis=0), 3).tolist(),
                        feedforward_a=np.round(np.median(ffs, axis=0), 3).tolist(),
                        follower_current_a=np.round(np.median(cur, axis=0), 3).tolist(),
                    )
                )
        return out
    finally:
        lead.close()
        foll.close()


def table(rig: RigConfig, results: list[PoseResult]) -> str:
    names = rig.arm(rig.pairs[0].follower).joint_names
    lines = [
        "| pose (rad) | feedforward | follower drift in 2 s (rad) | median gate per joint (A) | max gate (A) |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        gate = ", ".join(f"{n} {g:.3f}" for n, g in zip(names, r.gate_a) if g >= 0.005) or "all < 0.005"
        lines.append(
            f"| {', '.join(f'{x:+.2f}' for x in r.pose_rad)} | {'on' if r.feedforward else 'off'} | "
            f"{r.drift_rad:.4f} | {gate} | {max(r.gate_a):.3f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m server.tools.ff_check",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--rig", action="append", choices=sorted(POSES), help="rig(s) to check (default: all)")
    p.add_argument("--json", action="store_true", help="print JSON instead of Markdown tables")
    args = p.parse_args(argv)
    for name in args.rig or sorted(POSES):
        rig = load_rig(shipped_config(name))
        results = check_rig(rig, POSES[name])
        if args.json:
            print(msgspec.json.encode({"rig": name, "results": results}).decode())
        else:
            print(f"\n### {name} ({rig.pairs[0].leader} -> {rig.pairs[0].follower}), IGBT, hands off\n")
            print(table(rig, results))
    return 0


if __name__ == "__main__":
    from server.cli import run_tool

    sys.exit(run_tool("python -m server.tools.ff_check", main))
