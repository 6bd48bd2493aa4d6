"""Cost of one World.step (the emulator's physics) in Python: median and p99 per step.

Goal (issue 3): a 6-DoF UrdfArmWorld step roughly 20-40 us, so the emulator can run its
physics at 2 kHz and more on one core next to the bus. Cases:

- single link, the paper's plant (viscous only) and with Coulomb friction plus the obstacle
  engaged (a constant push held at the stop);
- 6-DoF test arm (tests/data/six_dof_arm.urdf) in free motion, with a table obstacle it is
  not touching, resting on the table (several spheres in contact plus a joint limit), and
  with an operator force at the end effector.

Usage:
    .venv/bin/python benchmarks/bench_world.py [--steps 20000] [--dt 5e-4]
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from agents.sim.single_link import SingleLinkWorld
from agents.sim.urdf_arm import UrdfArmWorld
from agents.sim.world import World
from agents.sim.world_config import FrictionConfig, ObstacleConfig, SingleLinkConfig, UrdfArmConfig

SIX_DOF = Path(__file__).resolve().parent.parent / "tests" / "data" / "six_dof_arm.urdf"


def time_steps(world: World, motor: Callable[[], np.ndarray], dt_s: float, steps: int) -> np.ndarray:
    """Per-step wall time in microseconds (the torque callback is outside the timed region)."""
    out = np.empty(steps)
    clock = time.perf_counter_ns
    for i in range(steps):
        tau = motor()
        t0 = clock()
        world.step(tau, dt_s)
        out[i] = (clock() - t0) * 1e-3
    return out


def cases(dt_s: float) -> list[tuple[str, World, Callable[[], np.ndarray], int]]:
    """(label, world, torque source, warm-up steps) for every benchmarked situation."""
    zero1 = np.zeros(1)
    paper = SingleLinkWorld()
    stop_cfg = SingleLinkConfig(obstacle_rad=0.0, friction=FrictionConfig(viscous_n_m_s_per_rad=0.01, coulomb_n_m=0.01))
    at_stop = SingleLinkWorld(stop_cfg)
    push1 = np.full(1, 0.1)

    zero6 = np.zeros(6)
    free = UrdfArmWorld(SIX_DOF)
    free.reset(np.array([0.3, 0.2, -0.3, 0.1, 0.2, 0.1]))
    held = UrdfArmWorld(SIX_DOF)
    held.reset(np.array([0.3, 0.2, -0.3, 0.1, 0.2, 0.1]))
    table = ObstacleConfig(kind="plane", point_m=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0))
    above = UrdfArmWorld(SIX_DOF, UrdfArmConfig(obstacles=[table]))
    above.reset(np.array([0.0, 0.2, -0.3, 0.0, 0.0, 0.0]))
    resting = UrdfArmWorld(
        SIX_DOF, UrdfArmConfig(obstacles=[table], friction=FrictionConfig(viscous_n_m_s_per_rad=0.02))
    )
    resting.reset(np.array([0.0, 0.3, -0.3, 0.0, 0.0, 0.0]))
    pushed = UrdfArmWorld(SIX_DOF, UrdfArmConfig(friction=FrictionConfig(viscous_n_m_s_per_rad=0.05, coulomb_n_m=0.02)))
    pushed.set_operator_force("ee_link", (0.5, 0.0, -0.5))
    return [
        ("single link, paper plant", paper, lambda: zero1, 0),
        ("single link, Coulomb + pushed against the obstacle", at_stop, lambda: push1, 4000),
        ("6-DoF, free motion", free, lambda: zero6, 0),
        ("6-DoF, gravity-compensated (hold)", held, held.gravity_torque_n_m, 0),
        ("6-DoF, table obstacle not touched", above, above.gravity_torque_n_m, 0),
        ("6-DoF, resting on the table (7 spheres, 1 limit)", resting, lambda: zero6, 6000),
        ("6-DoF, operator force at ee + Coulomb", pushed, lambda: zero6, 0),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="timed steps per case")
    parser.add_argument("--dt", type=float, default=5e-4, help="step in seconds")
    args = parser.parse_args()
    print(f"python {platform.python_version()} on {platform.machine()}, dt = {args.dt} s, {args.steps} steps per case")
    print(f"{'case':52s} {'median us':>10s} {'p99 us':>8s}")
    for label, world, motor, warmup in cases(args.dt):
        for _ in range(warmup):
            world.step(motor(), args.dt)
        times = time_steps(world, motor, args.dt, args.steps)
        note = ""
        if hasattr(world, "contact_force_n"):
            touching = int(np.count_nonzero(np.any(world.contact_force_n() != 0.0, axis=1)))
            note = f"  ({touching} spheres touching at the end)" if touching else ""
        print(f"{label:52s} {np.median(times):10.1f} {np.percentile(times, 99):8.1f}{note}")


if __name__ == "__main__":
    main()
