"""The emulator's compiled physics core (agents/sim/_physics_core.c) against its numpy reference.

Two emulated buses are built alike, one stepping with the compiled core and one with the numpy
code of agents/sim/physics.py, and hypothesis drives both through the same random sequence:
register writes (every operating mode 0, 1, 3, 4, 5, 16, torque on and off, profiles, goals,
gains, direction, homing offset, limits, the Bus Watchdog, Shutdown), external torques, the
operator's hand, teleports, reboots, latches, a supply out of range, temperatures and overload
times near their trips, and runs of steps. After every operation every array of the physics, its
edge controller and its world, and every servo's control table, must agree to 1e-9 (the core
repeats the reference's operations in order, so in practice they are equal to the bit).

The buses: the paper's single link (with gravity, Coulomb friction, an obstacle), the default
LinkWorld with a non-identity joint map and with two servos on one joint, a world the core does
not know (stepped in Python between its two halves), Koch's follower (URDF, an obstacle) and
ALOHA's left follower (URDF, shadow servos on the shoulder and elbow).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agents.config import load_rig
from agents.dynamixel.table import HardwareError
from agents.errors import ConfigError
from agents.resources import shipped_config
from agents.sim import physics
from agents.sim.emulator import Emulator, ServoSpec
from agents.sim.from_config import build_emulator
from agents.sim.physics import LinkWorld, PhysicsCore
from agents.sim.single_link import SingleLinkWorld
from agents.sim.world_config import FrictionConfig, SingleLinkConfig

BAUD = 1_000_000
MODES = (0, 1, 3, 4, 5, 16)

needs_core = pytest.mark.skipif(physics._load_core() is None, reason="the compiled physics core is not built")


class PythonWorld(LinkWorld):
    """A world the core does not know: it steps in Python between before_world and after_world."""

    def __init__(self) -> None:
        super().__init__(3, inertia_kg_m2=2e-3, damping_n_m_s_per_rad=0.1)


def _single_link(core: PhysicsCore) -> Emulator:
    cfg = SingleLinkConfig(
        n_links=2,
        tilt_rad=math.pi / 3,
        link_mass_kg=0.05,
        com_distance_m=0.05,
        obstacle_rad=0.3,
        friction=FrictionConfig(viscous_n_m_s_per_rad=0.02, coulomb_n_m=0.01),
    )
    specs = [ServoSpec(dxl_id=1), ServoSpec(dxl_id=2, model="XL430-W250", servos=2)]
    return Emulator(specs, world=SingleLinkWorld(cfg), baud_rate_bps=BAUD, clock="manual", physics_core=core)


def _single_link_lower(core: PhysicsCore) -> Emulator:
    cfg = SingleLinkConfig(obstacle_rad=-0.2, obstacle_side="lower", link_inertia_kg_m2=1e-4)
    return Emulator(
        [ServoSpec(dxl_id=3, model="XL330-M288")],
        world=SingleLinkWorld(cfg),
        baud_rate_bps=BAUD,
        clock="manual",
        edge_rate_hz=500.0,
        physics_core=core,
    )


def _link_world_mapped(core: PhysicsCore) -> Emulator:
    specs = [ServoSpec(dxl_id=5, joint_index=2), ServoSpec(dxl_id=6, model="XL330-M288", joint_index=0)]
    return Emulator(specs, baud_rate_bps=BAUD, clock="manual", edge_rate_hz=1000.0, physics_core=core)


def _link_world_shared(core: PhysicsCore) -> Emulator:
    specs = [
        ServoSpec(dxl_id=1, joint_index=0),
        ServoSpec(dxl_id=2, model="XM540-W270", joint_index=0),
        ServoSpec(dxl_id=3, model="XL430-W250", joint_index=1),
    ]
    return Emulator(specs, baud_rate_bps=BAUD, clock="manual", physics_core=core)


def _python_world(core: PhysicsCore) -> Emulator:
    specs = [ServoSpec(dxl_id=5, joint_index=2), ServoSpec(dxl_id=6, model="XL330-M288", joint_index=0)]
    return Emulator(specs, world=PythonWorld(), baud_rate_bps=BAUD, clock="manual", physics_core=core)


def _rig(name: str, arm: str) -> Callable[[PhysicsCore], Emulator]:
    def build(core: PhysicsCore) -> Emulator:
        return build_emulator(load_rig(shipped_config(name)), arm, clock="manual", physics_core=core)

    return build


BUSES: dict[str, Callable[[PhysicsCore], Emulator]] = {
    "single_link": _single_link,
    "single_link_lower": _single_link_lower,
    "link_world_mapped": _link_world_mapped,
    "link_world_shared": _link_world_shared,
    "python_world": _python_world,
    "koch_follower": _rig("koch", "follower"),
    "aloha_left_follower": _rig("aloha", "left_follower"),
}

# (register, lowest, highest) of the random writes; None: the model's range for that register
WRITES: list[tuple[str, int | None, int | None]] = [
    ("torque_enable", 0, 1),
    ("goal_position", -6000, 10000),
    ("goal_current", None, None),
    ("goal_velocity", -300, 300),
    ("goal_pwm", None, None),
    ("profile_velocity", 0, 400),
    ("profile_acceleration", 0, 150),
    ("position_p_gain", 0, 3000),
    ("position_i_gain", 0, 3000),
    ("position_d_gain", 0, 4000),
    ("velocity_p_gain", 0, 3000),
    ("velocity_i_gain", 0, 5000),
    ("drive_mode", 0, 1),
    ("homing_offset", -3000, 3000),
    ("bus_watchdog", 0, 3),
    ("shutdown", 0, 63),
    ("temperature_limit", 25, 80),
    ("current_limit", None, None),
    ("pwm_limit", 0, 885),
]

u = st.floats(0.0, 1.0)
OPS = st.one_of(
    st.tuples(st.just("write"), st.integers(0, 6), st.integers(0, len(WRITES) - 1), u),
    st.tuples(st.just("mode"), st.integers(0, 6), st.sampled_from(MODES)),
    st.tuples(st.just("steps"), st.integers(1, 120)),
    st.tuples(st.just("external"), st.integers(0, 6), st.floats(-1.5, 1.5)),
    st.tuples(st.just("grip"), st.floats(-1.0, 1.0), st.floats(0.0, 20.0), st.floats(0.0, 0.5), u),
    st.tuples(st.just("release")),
    st.tuples(st.just("teleport"), st.integers(0, 6), st.floats(-0.5, 0.5)),
    st.tuples(st.just("communicate")),
    st.tuples(st.just("reboot"), st.integers(0, 6)),
    st.tuples(st.just("latch"), st.integers(0, 6)),
    st.tuples(st.just("supply"), st.integers(0, 6), st.floats(5.0, 16.0)),
    st.tuples(st.just("heat"), st.integers(0, 6), st.floats(55.0, 90.0)),
    st.tuples(st.just("overload"), st.integers(0, 6), st.floats(2.9, 3.1)),
)


def apply(emu: Emulator, op: tuple[Any, ...]) -> None:
    """One operation on one emulated bus (both buses get the same ones; "steps" goes to both
    at once, see :func:`apply_both`)."""
    ph = emu.physics
    servos = emu.servos
    kind = op[0]
    if kind == "steps":
        for _ in range(op[1]):
            ph.step()
        return
    if kind == "communicate":
        ph.note_communication()
        return
    if kind == "release":
        hand = getattr(emu.world, "hand", None)
        if hand is not None:
            hand.release()
        return
    if kind == "grip":
        if getattr(emu.world, "hand", None) is not None:
            ids = [s.dxl_id for s in servos]
            n = len(ids)
            max_torque = None if op[4] < 0.3 else [op[4]] * n
            emu.grip(ids, [op[1]] * n, [op[2]] * n, [op[3]] * n, max_torque)
        return
    k = op[1] % len(servos)
    s = servos[k]
    if kind == "write":
        name, lo, hi = WRITES[op[2]]
        reg = s.model.registers.get(name)
        if reg is None:
            return
        lo = reg.minimum if lo is None else lo
        hi = reg.maximum if hi is None else hi
        assert lo is not None and hi is not None
        emu.write_register(s.dxl_id, name, lo + round(op[3] * (hi - lo)))
    elif kind == "mode":  # as a client does it: torque off, the mode, torque on
        emu.write_register(s.dxl_id, "torque_enable", 0)
        emu.write_register(s.dxl_id, "operating_mode", op[2])
        emu.write_register(s.dxl_id, "torque_enable", 1)
    elif kind == "external":
        emu.set_external_torque(s.dxl_id, op[2])
    elif kind == "teleport":  # not far into an obstacle or beyond a URDF limit: the stops are stiff
        j = ph.joint[k]
        lo, hi = getattr(emu.world, "lower_limit_rad", None), getattr(emu.world, "upper_limit_rad", None)
        q = op[2] if lo is None or hi is None else min(max(op[2], lo[j]), hi[j])
        emu.world.q_rad[j] = q
        ph.invalidate_present()
    elif kind == "reboot":
        emu.logic.reboot(k)
    elif kind == "latch":
        emu.latch_hardware_error(s.dxl_id, HardwareError.ELECTRICAL_SHOCK)
    elif kind == "supply":
        emu.set_supply_voltage(s.dxl_id, op[2])
    elif kind == "heat":
        ph.temperature_c[k] = op[2]
    elif kind == "overload":
        ph.overload_s[k] = op[2]
    else:  # pragma: no cover - a typo in OPS
        raise AssertionError(op)


SCRATCH = {"world._jac_buffer", "_present_raw"}
"""Scratch space, not state (UrdfArmWorld fills its rows before it reads them; np.empty; the
compiled core's present values, compared through the control tables that ``state`` packs)."""


def arrays_of(obj: object, prefix: str) -> dict[str, np.ndarray]:
    arrays = {f"{prefix}{name}": v for name, v in vars(obj).items() if isinstance(v, np.ndarray)}
    return {key: v for key, v in arrays.items() if key not in SCRATCH}


def state(emu: Emulator) -> dict[str, Any]:
    """Every array of the bus's physics, edge controller and world, its clock and the control tables."""
    ph = emu.physics
    out: dict[str, Any] = {**arrays_of(ph, ""), **arrays_of(ph.edge, "edge."), **arrays_of(emu.world, "world.")}
    for part in ("plant", "hand"):
        if hasattr(emu.world, part):
            out.update(arrays_of(getattr(emu.world, part), f"world.{part}."))
    out["world.contact_torque_n_m()"] = emu.world.contact_torque_n_m()
    for k in range(len(emu.servos)):
        ph.publish(k)
    out["memory"] = [bytes(s.mem) for s in emu.servos]
    out["clock"] = (ph.t_s, ph.steps)
    return out


def assert_same(ref: Emulator, core: Emulator, where: str) -> None:
    a, b = state(ref), state(core)
    assert a.keys() == b.keys(), where
    for key, x in a.items():
        y = b[key]
        if isinstance(x, np.ndarray) and x.dtype.kind == "f":
            np.testing.assert_allclose(y, x, rtol=1e-9, atol=1e-12, err_msg=f"{key} after {where}")
        elif isinstance(x, np.ndarray):
            np.testing.assert_array_equal(y, x, err_msg=f"{key} after {where}")
        else:
            assert y == x, f"{key} after {where}"


def apply_both(ref: Emulator, core: Emulator, op: tuple[Any, ...], where: str, *, every_op: bool = True) -> None:
    """``op`` on both buses; a run of steps is compared after every step (the arrays the core
    binds, exactly first: cheap), everything after the operation (``every_op=False``: only after
    a run of steps)."""
    if op[0] != "steps":
        apply(ref, op)
        apply(core, op)
        if every_op:
            assert_same(ref, core, where)
    else:
        b = core.physics._core_arrays()
        for i in range(op[1]):
            ref.physics.step()
            core.physics.step()
            a = ref.physics._core_arrays()  # (the reference's EdgeController.step rebinds its arrays)
            for key, x in a.items():
                if key not in SCRATCH and not np.array_equal(x, b[key]):
                    np.testing.assert_allclose(b[key], x, rtol=1e-9, atol=1e-12, err_msg=f"{key}, step {i} of {where}")
        assert_same(ref, core, where)


def assert_still_bound(emu: Emulator) -> None:
    """The compiled core holds pointers: no attribute may have been rebound to a new array."""
    ph = emu.physics
    now = ph._core_arrays()
    for key, array in ph._core_bound.items():
        assert now[key] is array, f"{key} was rebound; the compiled core still steps the old array"


@needs_core
@pytest.mark.parametrize("bus", list(BUSES))
@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(OPS, min_size=5, max_size=25))
def test_compiled_core_steps_like_the_numpy_reference(bus: str, ops: list[tuple[Any, ...]]) -> None:
    ref, core = BUSES[bus]("numpy"), BUSES[bus]("c")
    assert (ref.physics.implementation, core.physics.implementation) == ("numpy", "c")
    for emu in (ref, core):  # torque on everywhere first, so that most sequences move something
        for s in emu.servos:
            emu.write_register(s.dxl_id, "torque_enable", 1)
    ops = [*ops, ("steps", 200)]
    for i, op in enumerate(ops):
        apply_both(ref, core, op, f"operation {i} {op}")
    assert_still_bound(core)


def _write(k: int, name: str, u: float) -> tuple[Any, ...]:
    return ("write", k, [w[0] for w in WRITES].index(name), u)


@needs_core
@pytest.mark.slow
@pytest.mark.parametrize("bus", list(BUSES))
def test_a_long_run_in_every_mode_agrees(bus: str) -> None:
    """Hundreds of steps per mode, without hypothesis's shrinking: integrators (I gains) and
    saturation (goal steps), profiles on and off, pushes, the hand, and a Bus Watchdog that trips."""
    ref, core = BUSES[bus]("numpy"), BUSES[bus]("c")
    rng = np.random.default_rng(17)
    n = len(ref.servos)
    for mode in MODES:
        ops: list[tuple[Any, ...]] = []
        for k in range(n):
            profile = float(rng.uniform()) if rng.uniform() < 0.6 else 0.0
            ops += [("mode", k, mode), _write(k, "profile_velocity", profile)]
            ops += [_write(k, "profile_acceleration", float(rng.uniform()) if rng.uniform() < 0.6 else 0.0)]
            for gain in ("position_p_gain", "position_i_gain", "velocity_p_gain", "velocity_i_gain"):
                ops.append(_write(k, gain, float(rng.uniform(0.2, 1.0))))
        for r in range(4):
            for k in range(n):
                for goal in ("goal_position", "goal_current", "goal_velocity", "goal_pwm"):
                    ops.append(_write(k, goal, float(rng.uniform())))
            k = int(rng.integers(n))
            ops += [("external", k, float(rng.uniform(-0.5, 0.5))), ("communicate",), ("steps", 100)]
            if r == 1:
                ops += [("grip", 0.3, 5.0, 0.05, 0.5), ("steps", 100), ("release",)]
        ops += [_write(0, "bus_watchdog", 1 / 3), ("steps", 100), _write(0, "bus_watchdog", 0.0)]  # 20 ms
        for i, op in enumerate(ops):
            apply_both(ref, core, op, f"mode {mode}, operation {i} {op}", every_op=False)
    assert_still_bound(core)


def test_the_compiled_core_is_built() -> None:
    """`pip install -e .` (make venv) and the wheel build it; the extension is optional, so a
    failed build would otherwise only show as the fallback's warning."""
    assert physics._load_core() is not None, physics._core_error
    assert BUSES["single_link"]("auto").physics.implementation == "c"


def test_the_environment_variable_chooses_the_implementation(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(physics.CORE_ENV, "numpy")
    assert BUSES["single_link"](None).physics.implementation == "numpy"  # type: ignore[arg-type]
    monkeypatch.setenv(physics.CORE_ENV, "fast")
    with pytest.raises(ConfigError, match="IGBT_PHYSICS_CORE"):
        BUSES["single_link"](None)  # type: ignore[arg-type]


def test_without_the_extension_numpy_runs_with_one_warning(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(physics, "_core_module", None)
    monkeypatch.setattr(physics, "_core_error", "ImportError: no module named agents.sim._physics_core")
    monkeypatch.setattr(physics, "_warned_numpy", False)
    with caplog.at_level(logging.WARNING, logger="agents.sim.physics"):
        first = BUSES["single_link"]("auto")
        BUSES["single_link"]("auto")
    assert first.physics.implementation == "numpy"
    warnings = [r for r in caplog.records if "compiled physics core" in r.getMessage()]
    assert len(warnings) == 1
    assert "no module named" in warnings[0].getMessage() and "numpy" in warnings[0].getMessage()
    with pytest.raises(ConfigError, match="does not import"):
        BUSES["single_link"]("c")


@needs_core
@pytest.mark.parametrize("bus", list(BUSES))
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    values=st.lists(
        st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-1e4, 1e4)), min_size=6, max_size=6
    ),
    mode=st.sampled_from(MODES),
)
def test_present_values_agree_on_any_state(bus: str, values: list[float], mode: int) -> None:
    """The compiled present values (one call per read) equal the numpy reference on states no
    physics run reaches: NaN, infinities, huge positions, currents and voltages; a value that is
    not a number reads 0 in both."""
    ref, core = BUSES[bus]("numpy"), BUSES[bus]("c")
    for emu in (ref, core):
        ph = emu.physics
        for s in emu.servos:
            emu.write_register(s.dxl_id, "torque_enable", 0)
            emu.write_register(s.dxl_id, "operating_mode", mode)
            emu.write_register(s.dxl_id, "torque_enable", 1)
        q, dq, cur, volt, temp, traj = values
        ph.world.q_rad[:] = q
        ph.world.dq_rad_s[:] = dq
        ph.current_a[:] = cur
        ph.voltage[:] = volt
        ph.temperature_c[:] = temp
        ph.traj_vel[:] = traj
        ph.invalidate_present()
    expected, got = ref.physics._present(), core.physics._present()
    assert got == expected
    assert all(type(v) is int for row in got for v in row)


@needs_core
@pytest.mark.parametrize("bus", list(BUSES))
@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(OPS, min_size=5, max_size=25))
def test_a_batch_of_steps_is_the_same_steps_one_by_one(bus: str, ops: list[tuple[Any, ...]]) -> None:
    """``advance(n)`` (one compiled call for a world in C, stopping at each latch candidate for the
    Python decision) leaves every array and register as n calls of ``step()`` do."""
    one, batch = BUSES[bus]("c"), BUSES[bus]("c")
    for emu in (one, batch):
        for s in emu.servos:
            emu.write_register(s.dxl_id, "torque_enable", 1)
    ops = [*ops, ("overload", 0, 3.0), ("steps", 300), ("heat", 1, 80.0), ("steps", 300)]
    for i, op in enumerate(ops):
        if op[0] == "steps":
            for _ in range(op[1]):
                one.physics.step()
            batch.physics.advance(op[1])
        else:
            apply(one, op)
            apply(batch, op)
        a, b = state(one), state(batch)
        for key, x in a.items():
            if isinstance(x, np.ndarray):
                np.testing.assert_array_equal(b[key], x, err_msg=f"{key} after operation {i} {op}")
            else:
                assert b[key] == x, f"{key} after operation {i} {op}"
    assert_still_bound(batch)
