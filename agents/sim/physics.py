"""The physics behind one emulated bus: edge controller, motor model, world, protection.

Per edge period and vectorised over the servos of the bus: goals from the control table
(with the velocity-based profile), the edge controller (agents/sim/edge.py), a DC-motor
model (voltage- or current-driven by mode), the world step, then overload / thermal /
watchdog protection. The design, the gain mapping (:func:`si_gains`) and its figures are in
docs/emulator.md, section "Physics".
"""

from __future__ import annotations

import logging
import math
import os
import struct
from typing import Any, Literal

import numpy as np

from agents.dynamixel.modes import OperatingMode
from agents.dynamixel.table import HardwareError, MotorModel
from agents.errors import ConfigError
from agents.sim.edge import EdgeController, EdgeGains, clip_small
from agents.sim.plant import LinkPlant
from agents.sim.servo import Servo
from agents.sim.single_link import SingleLinkWorld
from agents.sim.world import World

logger = logging.getLogger(__name__)

PhysicsCore = Literal["auto", "c", "numpy"]
CORE_ENV = "IGBT_PHYSICS_CORE"
"""Environment variable choosing the implementation of :meth:`BusPhysics.step`: "c" (the
compiled core, agents/sim/_physics_core.c; an error if it is not built), "numpy" (the reference)
or "auto" (the default: the compiled core if it imports, else numpy with one warning)."""
_core_module: Any = None
_core_error = ""


def _load_core() -> Any:
    """The compiled core's module, or None (and the reason in ``_core_error``)."""
    global _core_module, _core_error
    if _core_module is None and not _core_error:
        try:
            from agents.sim import _physics_core  # type: ignore[attr-defined]

            _core_module = _physics_core
        except ImportError as exc:
            _core_error = f"{type(exc).__name__}: {exc}"
    return _core_module


_warned_numpy = False


def _choose_core(core: PhysicsCore | None) -> Any:
    """The compiled core's module for ``core`` (None: the environment's choice), or None for numpy."""
    global _warned_numpy
    choice = core if core is not None else os.environ.get(CORE_ENV, "auto") or "auto"
    if choice not in ("auto", "c", "numpy"):
        raise ConfigError(f"{CORE_ENV}={choice!r} is not valid; use 'auto', 'c' or 'numpy'")
    if choice == "numpy":
        return None
    module = _load_core()
    if module is None and choice == "c":
        raise ConfigError(
            f"{CORE_ENV}=c but the compiled physics core does not import ({_core_error}); "
            "build it with `pip install -e .` (needs a C compiler) or use 'numpy'"
        )
    if module is None and not _warned_numpy:
        _warned_numpy = True
        logger.warning(
            "the emulator's compiled physics core (agents/sim/_physics_core.c) does not import (%s): its "
            "physics runs in numpy, 150-300 us per step instead of about 1 us (plus a URDF world's own "
            "20-40 us); an idle emulated bus at 2 kHz takes half a core instead of a tenth. Reinstall with "
            "a C compiler present (`pip install -e .` or `make venv`) to build it.",
            _core_error,
        )
    return module


_CURRENT, _VELOCITY, _POSITION = int(OperatingMode.CURRENT), int(OperatingMode.VELOCITY), int(OperatingMode.POSITION)
_EXT, _CBP, _PWM = (
    int(OperatingMode.EXTENDED_POSITION),
    int(OperatingMode.CURRENT_BASED_POSITION),
    int(OperatingMode.PWM),
)

OVERLOAD_FRACTION = 0.8
"""|current| above this fraction of the stall current feeds the overload integrator."""
OVERLOAD_TRIP_S = 3.0
AMBIENT_C = 25.0
THERMAL_RISE_AT_STALL_C = 55.0
THERMAL_TAU_S = 120.0

_ACC_UNIT_RAD_S2 = 214.577 * 2.0 * math.pi / 3600.0  # Profile Acceleration: 214.577 rev/min^2 per unit
_GOALS = struct.Struct("<hhiIIi")  # 100..119: goal pwm, goal current, goal velocity, profile acc/vel, goal position
_INT16_MAX = 32767.0
"""Present Current (and Present Load) is a signed 2-byte register: a current past it reads at its end."""
_PRESENT = struct.Struct(
    "<HBBhhiiiiHB"
)  # 120..146: tick, moving, moving status, pwm, current, vel, pos, vtraj, ptraj, volt, temp


class LinkWorld:
    """Default world: independent links (motor + horn), one per joint, on a LinkPlant."""

    def __init__(self, n_joints: int, inertia_kg_m2: float = 1e-3, damping_n_m_s_per_rad: float = 0.05) -> None:
        self.n_joints = n_joints
        self.plant = LinkPlant(n_joints, inertia_kg_m2, damping_n_m_s_per_rad)
        self.external_torque_n_m = np.zeros(n_joints)

    @property
    def q_rad(self) -> np.ndarray:
        return self.plant.q_rad

    @property
    def dq_rad_s(self) -> np.ndarray:
        return self.plant.dq_rad_s

    def step(self, motor_torque_n_m: np.ndarray, dt_s: float, damping_n_m_s_per_rad: np.ndarray | None = None) -> None:
        self.plant.step(motor_torque_n_m + self.external_torque_n_m, dt_s, damping_n_m_s_per_rad)

    def contact_torque_n_m(self) -> np.ndarray:
        return np.zeros(self.n_joints)


def command_unit_a(model: MotorModel) -> float:
    """The raw current unit the position gains act in (a PWM step for models without current sensing)."""
    return model.current_unit_a if model.current_unit_a is not None else model.stall_current_a / model.pwm_max_raw


def si_gains(model: MotorModel, p: int, i: int, d: int) -> tuple[float, float, float]:
    """(Kp A/rad, Ki A/(rad s), Kd A s/rad) from the raw Position P/I/D Gain registers."""
    scale = command_unit_a(model) / model.radians_per_tick
    return p / 128.0 * scale, i / 65536.0 * scale * 1000.0, d / 16.0 * scale / 1000.0


def si_velocity_gains(model: MotorModel, p: int, i: int) -> tuple[float, float]:
    """(Kvp A s/rad, Kvi A/rad) from the raw Velocity P/I Gain registers."""
    scale = command_unit_a(model) / model.velocity_unit_rad_s
    return p / 128.0 * scale, i / 65536.0 * scale * 1000.0


class BusPhysics:
    """Vectorised physics of the servos of one bus, stepping a shared world."""

    def __init__(
        self,
        servos: list[Servo],
        joint_index: list[int],
        world: World | None,
        edge_rate_hz: float,
        servos_per_joint: list[int] | None = None,
        *,
        core: PhysicsCore | None = None,
    ) -> None:
        """``core``: the implementation of :meth:`step` (None: the ``IGBT_PHYSICS_CORE``
        environment variable's, default "auto"; see :data:`CORE_ENV`)."""
        n = len(servos)
        self.servos = servos
        self.n = n
        self.dt_s = 1.0 / edge_rate_hz
        self.joint = np.asarray(joint_index, dtype=np.int64)
        if world is None:
            world = LinkWorld(int(self.joint.max()) + 1)
        self.world: World = world
        if np.any(self.joint >= world.n_joints) or np.any(self.joint < 0):
            raise ConfigError(
                f"joint_index {joint_index} out of range for a world of {world.n_joints} joints; "
                f"use 0..{world.n_joints - 1} in ServoSpec(joint_index=...)"
            )
        models = [s.model for s in servos]
        self.i_stall = np.array([m.stall_current_a for m in models])
        self.w0 = np.array([m.no_load_speed_rad_s for m in models])
        # Torque on the joint per ampere of this servo: a shadow servo doubles it.
        self.kt = np.array([m.torque_constant_n_m_per_a for m in models]) * np.asarray(
            servos_per_joint if servos_per_joint is not None else [1] * n, dtype=float
        )
        self.rpt = np.array([m.radians_per_tick for m in models])
        self.unit_a = np.array([command_unit_a(m) for m in models])
        self.vel_unit = np.array([m.velocity_unit_rad_s for m in models])
        self.edge = EdgeController(
            n,
            EdgeGains(kp_a_per_rad=0.0, kd_a_s_per_rad=0.0, derivative_on="measurement"),
            current_limit_a=self.i_stall,
            implicit_derivative=True,
        )
        z = np.zeros
        self.torque_on = z(n, dtype=bool)
        self.mode = np.full(n, _POSITION, dtype=np.int64)
        self.direction = np.ones(n)
        self.homing_ticks = z(n)
        self.goal_ticks = z(n)  # Goal Position minus Homing Offset, in actual ticks
        self.traj_ticks = z(n)
        self.goal_current_a = z(n)
        self.goal_pwm = z(n)  # fraction of full voltage
        self.goal_velocity = z(n)  # rad/s, servo frame
        self.current_limit_a = self.i_stall.copy()
        self.pwm_limit = np.ones(n)
        self.profile_ticks_s = z(n)
        self.profile_acc_ticks_s2 = z(n)
        self.traj_vel = z(n)  # ticks/s of the profile
        self.kvp = z(n)
        self.kvi = z(n)
        self.vel_integral = z(n)
        self.turn_offset = z(n)  # whole turns removed by reboot / Clear
        self.current_a = z(n)
        self.voltage = z(n)
        self.temperature_c = np.full(n, AMBIENT_C)
        self.supply_v = np.array([m.nominal_voltage_v for m in models])
        self.overload_s = z(n)
        self.watchdog_s = z(n)
        self.last_comm_s = z(n)
        self.watchdog_tripped = z(n, dtype=bool)
        self.t_s = 0.0
        self.steps = 0
        self._turn_rad = z(n)
        self._unique_joints = len(set(joint_index)) == len(joint_index)
        self._identity_joints = list(joint_index) == list(range(n))
        self._masks_dirty = True
        self._present_at = -1
        self._present_cache: tuple[list, ...] = ()
        self._measures = np.array([m.measures_current for m in models])
        self._cur_unit = np.array([m.current_unit_a or 1.0 for m in models])
        # Every array the step writes is allocated once and updated in place, so that the
        # compiled core can hold pointers to them (see _bind_core).
        self._full = z(n)
        self._emf_a_s_per_rad = z(n)
        self._mode_flags = z(4, dtype=np.int64)  # any servo with a profile, in mode 3, 1, 16
        self._over = z(n, dtype=bool)  # the overload integrator is past OVERLOAD_TRIP_S
        self._wd = z(n, dtype=bool)  # the Bus Watchdog's period passed without an instruction
        self._present_raw = z(9 * n, dtype=np.int64)  # _present's rows, filled by the compiled core
        self._torque_n_m = z(world.n_joints)  # what the step hands to world.step (reused)
        self._damping_n_m_s_per_rad = z(world.n_joints)
        for k in range(n):
            self.hold_position(k)  # power-on: Goal Position reads Present Position
            self.refresh(k, 0, len(servos[k].mem))
        self._core: Any = None
        self._core_world = False  # the compiled core steps the world too
        self._hand = getattr(world, "hand", None)
        module = _choose_core(core)
        if module is not None:
            self._bind_core(module)

    @property
    def implementation(self) -> str:
        """The implementation of :meth:`step`: "c" (the compiled core) or "numpy" (the reference)."""
        return "numpy" if self._core is None else "c"

    def _world_kind(self, module: Any) -> int:
        world = self.world
        if type(world) is LinkWorld:
            return int(module.WORLD_LINK)
        if type(world) is SingleLinkWorld:
            return int(module.WORLD_SINGLE_LINK)
        return int(module.WORLD_PYTHON)

    def _core_arrays(self) -> dict[str, np.ndarray]:
        """The arrays the compiled core binds, by the keys of agents/sim/_physics_core.c's FIELDS."""
        edge, world = self.edge, self.world
        arrays = {
            name: getattr(self, name)
            for name in (
                "i_stall", "w0", "kt", "rpt", "direction", "_turn_rad", "_full", "_emf_a_s_per_rad",
                "goal_ticks", "traj_ticks", "traj_vel", "profile_ticks_s", "profile_acc_ticks_s2",
                "goal_current_a", "goal_pwm", "goal_velocity", "pwm_limit", "kvp", "kvi", "vel_integral",
                "current_a", "voltage", "temperature_c", "overload_s", "watchdog_s", "last_comm_s",
                "joint", "_mode_flags", "torque_on", "watchdog_tripped", "_over", "_wd",
                "_torque_n_m", "_damping_n_m_s_per_rad",
                "homing_ticks", "vel_unit", "supply_v", "_cur_unit", "mode", "_present_raw", "_measures",
            )
        }  # fmt: skip
        for name in (
            "kp", "ki", "kd", "current_limit_a", "goal_position_rad", "goal_current_a", "u_a",
            "damping_a_s_per_rad", "_prev_error", "_prev_position", "_derivative", "_integral", "mode",
        ):  # fmt: skip
            arrays[f"edge.{name}"] = getattr(edge, name)
        arrays["world.q_rad"] = world.q_rad
        arrays["world.dq_rad_s"] = world.dq_rad_s
        if isinstance(world, LinkWorld):
            arrays["world.external_torque_n_m"] = world.external_torque_n_m
            arrays["world.inertia_kg_m2"] = world.plant.inertia
            arrays["world.viscous_n_m_s_per_rad"] = world.plant.damping
        elif isinstance(world, SingleLinkWorld):
            arrays.update(world.core_arrays())
        return arrays

    def _bind_core(self, module: Any) -> None:
        """Hand the compiled core this bus's arrays (once: they are updated in place from now on)."""
        kind = self._world_kind(module)
        if self._identity_joints and self.world.n_joints == self.n:
            joints = module.JOINTS_IDENTITY
        elif self._unique_joints:
            joints = module.JOINTS_UNIQUE
        else:
            joints = module.JOINTS_SHARED
        single_link = None
        if kind == module.WORLD_SINGLE_LINK:
            assert isinstance(self.world, SingleLinkWorld)
            single_link = self.world.core_constants()
        self._core_bound = self._core_arrays()
        self._core = module.BusCore(self._core_bound, self.n, self.world.n_joints, self.dt_s, kind, joints, single_link)
        self._core_world = kind != module.WORLD_PYTHON

    # ---- control table -> arrays -----------------------------------------------
    def _servo_y(self, k: int) -> float:
        return float(self.direction[k] * self.world.q_rad[self.joint[k]])

    def actual_ticks(self, k: int) -> float:
        """Actual position in ticks (before Homing Offset), multi-turn."""
        return 2048.0 + self._servo_y(k) / self.rpt[k] - 4096.0 * self.turn_offset[k]

    def refresh(self, k: int, lo: int, hi: int) -> None:
        """Re-decode servo ``k``'s registers after a write that touched [lo, hi)."""
        s = self.servos[k]
        m = s.model
        self._present_at = -1
        if lo < 64:  # EEPROM: mode, direction, offsets, limits (and the masks; a profile on or off: below)
            self._masks_dirty = True
            new_mode = s.get("operating_mode")
            self.direction[k] = -1.0 if s.get("drive_mode") & 1 else 1.0
            self.homing_ticks[k] = s.get("homing_offset")
            self.pwm_limit[k] = s.get("pwm_limit") / m.pwm_max_raw
            self.current_limit_a[k] = (
                s.get("current_limit") * m.current_unit_a if m.current_unit_a is not None else self.i_stall[k]
            )
            self.watchdog_s[k] = max(s.get("bus_watchdog"), 0) * 0.02
            if new_mode != self.mode[k]:
                self.mode[k] = new_mode
                self.vel_integral[k] = 0.0
        goals_touched = (hi > 100 and lo < 120) or lo < 64
        if hi > 64 and lo <= 64:  # torque enable
            on = s.torque_on
            if on and s.hardware_error:
                s.set("torque_enable", 0)
                on = False
            if on and not self.torque_on[k]:
                if not lo <= 116 < hi:  # torque on holds where it is (unless this write set a goal)
                    self.hold_position(k)
                    goals_touched = True
                self.traj_ticks[k] = self.actual_ticks(k)
                self.traj_vel[k] = 0.0
                self.vel_integral[k] = 0.0
                self.edge.reset(self._edge_y(), index=k)
            self.torque_on[k] = on
        if hi > 76 and lo < 92:
            kp, ki, kd = si_gains(m, s.get("position_p_gain"), s.get("position_i_gain"), s.get("position_d_gain"))
            self.edge.kp[k], self.edge.ki[k], self.edge.kd[k] = kp, ki, kd
            self.kvp[k], self.kvi[k] = si_velocity_gains(m, s.get("velocity_p_gain"), s.get("velocity_i_gain"))
        if hi > 98 and lo <= 98:
            wd = s.get("bus_watchdog")
            self.watchdog_s[k] = max(wd, 0) * 0.02
            if wd >= 0:
                self.watchdog_tripped[k] = False
            self.last_comm_s[k] = self.t_s
        if goals_touched:  # goals (EEPROM: Homing Offset, units)
            pwm, cur, vel, pacc, pvel, goal = _GOALS.unpack_from(s.mem, 100)
            self.goal_pwm[k] = pwm / m.pwm_max_raw
            if m.measures_current:
                self.goal_current_a[k] = cur * m.current_unit_a
            self.goal_velocity[k] = vel * m.velocity_unit_rad_s
            profile = pvel * m.velocity_unit_rad_s / self.rpt[k]
            if (profile > 0) != (self.profile_ticks_s[k] > 0):  # _any_profile may change
                self._masks_dirty = True
            self.profile_ticks_s[k] = profile
            self.profile_acc_ticks_s2[k] = pacc * _ACC_UNIT_RAD_S2 / self.rpt[k]
            if self.mode[k] == _POSITION:  # the firmware refuses goals outside the limits; clamp stale ones
                goal = min(max(goal, s.get("min_position_limit")), s.get("max_position_limit"))
            self.goal_ticks[k] = goal - self.homing_ticks[k]

    def hold_position(self, k: int) -> None:
        """Goal Position := Present Position (power-on, reboot, factory reset, torque on), so the
        servo holds where it is; in Position mode (3) within one turn, as Present Position reads."""
        s = self.servos[k]
        actual = self.actual_ticks(k)
        if s.get("operating_mode") == _POSITION:
            actual %= 4096.0
        r = s.model.registers["goal_position"]
        assert r.minimum is not None and r.maximum is not None  # the table gives Goal Position its range
        pos = round(actual + s.get("homing_offset"))
        s.set("goal_position", min(max(pos, r.minimum), r.maximum))

    def _edge_y(self) -> np.ndarray:
        return self.direction * self.world.q_rad[self.joint] - self._turn_rad

    def reset_turns(self, k: int) -> None:
        """Drop whole turns (reboot, Clear): the actual position returns to one turn."""
        self.turn_offset[k] += math.floor(self.actual_ticks(k) / 4096.0)
        self._turn_rad[:] = 2.0 * np.pi * self.turn_offset

    def note_communication(self) -> None:
        self.last_comm_s[:] = self.t_s

    def latch(self, k: int, bit: HardwareError) -> None:
        """Latch a hardware error bit and turn the torque off."""
        s = self.servos[k]
        s.set("hardware_error_status", s.hardware_error | int(bit))
        s.set("torque_enable", 0)
        self.torque_on[k] = False

    # ---- stepping -----------------------------------------------------------------
    def _update_masks(self) -> None:
        mode = self.mode
        self._is_pos3 = mode == _POSITION
        self._any_pos3 = bool(self._is_pos3.any())
        self._voltage_mode = self._is_pos3 | (mode == _EXT) | (mode == _VELOCITY) | (mode == _PWM)
        self._is_vel = mode == _VELOCITY
        self._any_vel = bool(self._is_vel.any())
        self._is_pwm = mode == _PWM
        self._any_pwm = bool(self._is_pwm.any())
        self._any_profile = bool((self.profile_ticks_s > 0).any())
        self._pos_like = self._is_pos3 | (mode == _EXT) | (mode == _CBP)  # np.isin costs ~40 us here
        self._full[:] = self.i_stall * self.pwm_limit
        self._emf_a_s_per_rad[:] = np.where(self._voltage_mode, self.i_stall / self.w0, 0.0)
        self._mode_flags[:] = (self._any_profile, self._any_pos3, self._any_vel, self._any_pwm)
        self.edge.mode[:] = mode
        self.edge.current_limit_a[:] = np.where(self._voltage_mode, self._full, self.current_limit_a)
        self._masks_dirty = False

    def _step_profile(self, dt: float) -> None:
        """Velocity-based trapezoidal profile: Profile Velocity caps the speed, Profile
        Acceleration (0: unlimited) the change of speed, braking in time to stop at the goal."""
        pv, acc = self.profile_ticks_s, self.profile_acc_ticks_s2
        d = self.goal_ticks - self.traj_ticks
        v_stop = np.where(acc > 0, np.sqrt(2.0 * acc * np.abs(d)), np.inf)
        v_des = np.sign(d) * np.minimum(pv, v_stop)
        dv = np.where(acc > 0, np.clip(v_des - self.traj_vel, -acc * dt, acc * dt), v_des - self.traj_vel)
        v = self.traj_vel + dv
        nxt = self.traj_ticks + v * dt
        overshoot = (self.goal_ticks - nxt) * d <= 0  # reached (or passed) the goal this step
        on = pv > 0
        self.traj_ticks[:] = np.where(on & ~overshoot, nxt, self.goal_ticks)
        self.traj_vel[:] = np.where(on & ~overshoot, v, 0.0)

    def step(self) -> None:
        """Advance one edge period."""
        if self._masks_dirty:
            self._update_masks()
        core = self._core
        if core is None:
            self._step_numpy()
            return
        # The compiled core (agents/sim/_physics_core.c) does what _step_numpy does, on the same arrays.
        edge = self.edge
        if not edge._primed:
            edge.reset(self._edge_y())  # as EdgeController.step's first call does
        t_s = self.t_s + self.dt_s
        if self._core_world:
            hand = self._hand
            candidate = core.step(t_s, hand is not None and hand.active)
        else:
            core.before_world()
            self.world.step(self._torque_n_m, self.dt_s, self._damping_n_m_s_per_rad)
            candidate = core.after_world(t_s)
        self.t_s = t_s
        self.steps += 1
        if candidate:
            self._latch_candidates()

    @property
    def batches(self) -> bool:
        """True when :meth:`advance` runs its steps in one compiled call (the world is in C too)."""
        return self._core is not None and self._core_world

    def advance(self, n: int) -> None:
        """``n`` steps, as ``n`` calls of :meth:`step` do. With the world in C they run in one call
        per latch candidate (a step costs 0.4 us there, its Python call about ten times that)."""
        if not self.batches:
            for _ in range(n):
                self.step()
            return
        core, hand, edge = self._core, self._hand, self.edge
        while n > 0:
            if self._masks_dirty:
                self._update_masks()
            if not edge._primed:
                edge.reset(self._edge_y())
            done, self.t_s, candidate = core.steps(n, self.t_s, self.dt_s, hand is not None and hand.active)
            self.steps += done
            n -= done
            if candidate:
                self._latch_candidates()

    def _step_numpy(self) -> None:
        """The reference implementation of :meth:`step` (masks up to date)."""
        dt = self.dt_s
        world = self.world
        joint = self.joint
        y = self.direction * world.q_rad[joint] - self._turn_rad  # rad, servo frame, multi-turn
        w = self.direction * world.dq_rad_s[joint]
        if self._any_profile:
            self._step_profile(dt)
        else:
            self.traj_ticks[:] = self.goal_ticks
        goal_ticks = self.traj_ticks
        if self._any_pos3:  # single-turn position: the goal is within the present turn
            turns = np.floor((2048.0 + y / self.rpt) / 4096.0)
            goal_ticks = np.where(self._is_pos3, goal_ticks + 4096.0 * turns, goal_ticks)
        edge = self.edge
        edge.goal_position_rad[:] = (goal_ticks - 2048.0) * self.rpt
        edge.goal_current_a[:] = self.goal_current_a
        u = edge.step(y, dt)
        if self._any_vel:  # velocity mode: PI on velocity, its output a voltage
            err = self.goal_velocity - w
            self.vel_integral[:] = np.where(self._is_vel & self.torque_on, self.vel_integral + self.kvi * err * dt, 0.0)
            u = np.where(self._is_vel, np.clip(self.kvp * err + self.vel_integral, -self._full, self._full), u)
        emf = w / self.w0
        i_stall, lim = self.i_stall, self.pwm_limit
        v_cmd = u / i_stall
        if self._any_pwm:
            v_cmd = np.where(self._is_pwm, self.goal_pwm, v_cmd)
        # The parts of the current that are linear in the speed (the back-EMF of the voltage-driven
        # modes, the unsaturated D term) act on the end-of-step speed: as damping in the world's
        # implicit step. Explicit, they chatter on a light link (Kd dt / J > 2 at our edge rate).
        i_volt = i_stall * clip_small(v_cmd, -lim, lim)
        i_cur = clip_small(u, i_stall * (-lim - emf), i_stall * (lim - emf))
        on = self.torque_on
        i_drive = np.where(self._voltage_mode, i_volt, i_cur) * on
        b_servo = (edge.damping_a_s_per_rad + self._emf_a_s_per_rad) * on
        torque, damping = self._torque_n_m, self._damping_n_m_s_per_rad
        if self._identity_joints and world.n_joints == self.n:  # servo k drives joint k
            torque[:] = self.direction * self.kt * i_drive
            damping[:] = self.kt * b_servo
        elif self._unique_joints:
            torque[:] = 0.0
            damping[:] = 0.0
            torque[joint] = self.direction * self.kt * i_drive
            damping[joint] = self.kt * b_servo
        else:
            torque[:] = 0.0
            damping[:] = 0.0
            np.add.at(torque, joint, self.direction * self.kt * i_drive)
            np.add.at(damping, joint, self.kt * b_servo)
        world.step(torque, dt, damping)
        w_new = self.direction * world.dq_rad_s[joint]
        i = i_drive - b_servo * w_new
        self.current_a[:] = i
        self.voltage[:] = (i / i_stall + w_new / self.w0) * on
        self.t_s += dt
        self.steps += 1
        self._protect(dt)

    def _protect(self, dt: float) -> None:
        frac = np.abs(self.current_a) / self.i_stall
        self.overload_s[:] = np.where(
            frac > OVERLOAD_FRACTION, self.overload_s + dt, np.maximum(self.overload_s - dt, 0.0)
        )
        target = AMBIENT_C + THERMAL_RISE_AT_STALL_C * frac * frac
        self.temperature_c += (target - self.temperature_c) * (dt / THERMAL_TAU_S)
        wd, over = self._wd, self._over
        wd[:] = (
            (self.watchdog_s > 0)
            & self.torque_on
            & ~self.watchdog_tripped
            & (self.t_s - self.last_comm_s > self.watchdog_s)
        )
        over[:] = self.overload_s > OVERLOAD_TRIP_S
        if wd.any() or over.any() or self.temperature_c.max() > 60.0:
            self._latch_candidates()

    def _latch_candidates(self) -> None:
        """The latch decisions that need the control table, for the candidates of this step
        (``_over``, ``_wd``, a temperature above 60 C)."""
        over, wd = self._over, self._wd
        for k in range(self.n):
            s = self.servos[k]
            if over[k] and self.torque_on[k] and s.get("shutdown") & HardwareError.OVERLOAD:
                self.latch(k, HardwareError.OVERLOAD)
                self.overload_s[k] = 0.0
            if (
                self.temperature_c[k] > s.get("temperature_limit")
                and s.get("shutdown") & HardwareError.OVERHEATING
                and self.torque_on[k]
            ):
                self.latch(k, HardwareError.OVERHEATING)
            if wd[k]:
                self.trip_watchdog(k)

    def set_supply_voltage(self, k: int, volts: float) -> None:
        """Change servo ``k``'s input voltage; outside Min/Max Voltage Limit it latches Input Voltage."""
        s = self.servos[k]
        self.supply_v[k] = volts
        lo, hi = s.get("min_voltage_limit") / 10.0, s.get("max_voltage_limit") / 10.0
        if not lo <= volts <= hi and s.get("shutdown") & HardwareError.INPUT_VOLTAGE:
            self.latch(k, HardwareError.INPUT_VOLTAGE)

    def trip_watchdog(self, k: int) -> None:
        """Bus Watchdog error: stop (hold position / zero velocity, current, PWM), goals read-only."""
        s = self.servos[k]
        s.set("bus_watchdog", -1)
        self.watchdog_tripped[k] = True
        hold = self.actual_ticks(k)
        if self.mode[k] == _POSITION:
            hold = hold % 4096.0
        self.goal_ticks[k] = self.traj_ticks[k] = hold
        self.goal_velocity[k] = 0.0
        self.goal_pwm[k] = 0.0
        self.goal_current_a[k] = 0.0 if self.mode[k] == _CURRENT else self.goal_current_a[k]

    # ---- arrays -> control table -------------------------------------------------
    def _present(self) -> tuple[list, ...]:
        """Present values of every servo as raw ints, recomputed once per physics step: position,
        velocity, current, PWM, moving status, position and velocity trajectory, voltage,
        temperature. The compiled core computes them when it steps (one call instead of ~30 numpy
        operations on a few servos); :meth:`_present_numpy` is the reference."""
        if self._present_at == self.steps:
            return self._present_cache
        core = self._core
        if core is None:
            cache = self._present_numpy()
        else:
            if self._masks_dirty:  # as _present_numpy's _position_like(): the same state after it
                self._update_masks()
            core.present()
            n = self.n
            flat = self._present_raw.tolist()
            cache = tuple(flat[r * n : (r + 1) * n] for r in range(9))
        self._present_cache = cache
        self._present_at = self.steps
        return cache

    def _present_numpy(self) -> tuple[list, ...]:
        """:meth:`_present` in numpy (a value that is not a number reads 0)."""
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):  # NaN / inf read 0 / the limit
            return self._present_rows()

    def _present_rows(self) -> tuple[list, ...]:
        joint = self.joint
        actual = 2048.0 + (self.direction * self.world.q_rad[joint] - self._turn_rad) / self.rpt
        actual = np.where(self._is_pos3_now(), np.mod(actual, 4096.0), actual)
        pos = np.rint(actual + self.homing_ticks)
        vel = np.rint(self.direction * self.world.dq_rad_s[joint] / self.vel_unit)
        cur = np.where(
            self._measures,
            np.rint(np.clip(self.current_a / self._cur_unit, -_INT16_MAX, _INT16_MAX)),  # a 2-byte register
            np.rint(np.clip(self.current_a / self.i_stall * 1000.0, -1000.0, 1000.0)),
        )
        pwm = np.rint(np.clip(self.voltage, -1.0, 1.0) * 885.0)
        in_pos = self.torque_on & (np.abs(self.goal_ticks - actual) < 20.0) & self._position_like()
        ptraj = np.rint(self.traj_ticks + self.homing_ticks)
        vtraj = np.rint(self.traj_vel * self.rpt / self.vel_unit)
        ongoing = self.torque_on & (self.traj_ticks != self.goal_ticks)
        volt = np.rint(self.supply_v * 10.0)
        temp = np.rint(self.temperature_c)
        lim = 2.0**31 - 1
        status = in_pos.astype(np.int64) | (ongoing.astype(np.int64) << 1)
        rows = np.array([pos, vel, cur, pwm, status, ptraj, volt, temp, vtraj], dtype=float)
        np.clip(rows, -lim, lim, out=rows)  # the 4-byte registers (the others are within already)
        rows[np.isnan(rows)] = 0.0
        return tuple(rows.astype(np.int64).tolist())

    def invalidate_present(self) -> None:
        """Forget the cached present values (the world may have been changed from outside)."""
        self._present_at = -1

    def _is_pos3_now(self) -> np.ndarray:
        return self.mode == _POSITION

    def _position_like(self) -> np.ndarray:
        if self._masks_dirty:
            self._update_masks()
        return self._pos_like

    def publish(self, k: int) -> None:
        """Pack servo ``k``'s present values into its memory (addresses 120..146)."""
        pos, vel, cur, pwm, status, ptraj, volt, temp, vtraj = self._present()
        s = self.servos[k]
        mem = s.mem
        threshold = mem[24] | mem[25] << 8 | mem[26] << 16 | mem[27] << 24
        v = int(vel[k])
        tick = int(self.t_s * 1000.0 + 1e-6) % 32768
        _PRESENT.pack_into(
            mem,
            120,
            tick,
            1 if abs(v) > threshold else 0,
            int(status[k]),
            int(pwm[k]),
            int(cur[k]),
            v,
            int(pos[k]),
            int(vtraj[k]),
            int(ptraj[k]),
            int(volt[k]),
            max(0, min(255, int(temp[k]))),
        )
