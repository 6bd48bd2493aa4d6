"""Emulator physics and operating-mode semantics, driven through the real dynamixel-sdk.

All but one test use the manual clock (``emu.advance``) so they are deterministic.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler
from sim_port import SimPort

from agents.dynamixel.table import StatusError, get_model
from agents.sim.emulator import Emulator, ServoSpec
from agents.sim.physics import LinkWorld, si_gains
from agents.sim.single_link import SingleLinkWorld
from agents.sim.world_config import SingleLinkConfig

BAUD = 1_000_000
XM = get_model("XM430-W350")
assert XM.current_unit_a is not None  # the XM430 senses current
XM_CURRENT_UNIT_A: float = XM.current_unit_a
A = {name: r.address for name, r in XM.registers.items()}


def s32(v: int) -> int:
    return v - (1 << 32) if v >= 1 << 31 else v


def s16(v: int) -> int:
    return v - (1 << 16) if v >= 1 << 15 else v


class Bus:
    """A one- or two-servo emulated bus with an SDK client and small helpers."""

    def __init__(self, emu: Emulator) -> None:
        self.emu = emu
        self.port = SimPort(emu.port_path)
        assert self.port.openPort() and self.port.setBaudRate(BAUD)
        self.ph = PacketHandler(2.0)

    def w(self, name: str, value: int, dxl_id: int = 1) -> int:
        r = XM.reg(name)
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[r.size]
        res, err = fn(self.port, dxl_id, r.address, value & ((1 << (8 * r.size)) - 1))
        assert res == COMM_SUCCESS
        return err

    def r(self, name: str, dxl_id: int = 1) -> int:
        r = XM.reg(name)
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[r.size]
        value, res, _err = fn(self.port, dxl_id, r.address)
        assert res == COMM_SUCCESS
        return {
            1: lambda v: v - 256 if r.signed and v > 127 else v,
            2: s16 if r.signed else int,
            4: s32 if r.signed else int,
        }[r.size](value)

    def torque_on_at_present(self, dxl_id: int = 1) -> int:
        """The client's duty before torque on: Goal Position = Present Position."""
        present = self.r("present_position", dxl_id)
        assert self.w("goal_position", present, dxl_id) == 0
        assert self.w("torque_enable", 1, dxl_id) == 0
        return present


@pytest.fixture
def bus() -> Iterator[Bus]:
    with Emulator([ServoSpec(dxl_id=1)], baud_rate_bps=BAUD, clock="manual") as emu:
        b = Bus(emu)
        yield b
        b.port.closePort()


def test_position_mode_reaches_its_goal(bus: Bus) -> None:
    start = bus.torque_on_at_present()
    assert bus.w("goal_position", start + 500) == 0
    bus.emu.advance(0.05)
    assert bus.r("moving") == 1 and bus.r("present_velocity") > 0
    assert bus.r("present_current") > 0
    bus.emu.advance(1.0)
    assert abs(bus.r("present_position") - (start + 500)) <= 2
    assert bus.r("moving") == 0 and bus.r("moving_status") & 1
    assert bus.emu.joint_position_rad(1) == pytest.approx(500 * XM.radians_per_tick, abs=3e-3)


def test_torque_on_holds_the_present_position_whatever_goal_was_stored(bus: Bus) -> None:
    assert bus.r("goal_position") == bus.r("present_position") == 2048  # power-on: Goal = Present
    assert bus.w("goal_position", 100) == 0  # a stale goal, written while the torque is off
    assert bus.w("torque_enable", 1) == 0  # torque on: Goal Position := Present Position
    assert bus.r("goal_position") == 2048
    bus.emu.advance(1.5)
    assert abs(bus.r("present_position") - 2048) <= 1


def test_current_based_position_with_zero_goal_current_produces_no_torque(bus: Bus) -> None:
    assert bus.w("operating_mode", 5) == 0
    start = bus.torque_on_at_present()
    assert bus.w("goal_current", 0) == 0
    assert bus.w("goal_position", start + 1000) == 0
    bus.emu.advance(0.5)
    assert bus.r("present_position") == start
    assert bus.r("present_current") == 0


def test_current_based_position_current_is_limited_by_goal_current(bus: Bus) -> None:
    assert bus.w("operating_mode", 5) == 0
    start = bus.torque_on_at_present()
    assert bus.w("goal_current", 100) == 0
    assert bus.w("goal_position", start + 1000) == 0
    bus.emu.set_external_torque(1, -0.6)  # pushes back harder than 100 units (0.48 N m) can
    for _ in range(5):
        bus.emu.advance(0.02)
        assert abs(bus.r("present_current") - 100) <= 1
    assert bus.r("present_position") < start  # the joint yields
    bus.emu.set_external_torque(1, 0.0)
    assert bus.w("goal_current", 1193) == 0
    bus.emu.advance(1.0)
    assert abs(bus.r("present_position") - (start + 1000)) <= 3


def test_current_mode_holds_goal_current_and_torque_balances(bus: Bus) -> None:
    assert bus.w("operating_mode", 0) == 0
    assert bus.w("torque_enable", 1) == 0
    assert bus.w("goal_current", 200) == 0
    tau = 200 * XM_CURRENT_UNIT_A * XM.torque_constant_n_m_per_a
    bus.emu.set_external_torque(1, -tau)
    bus.emu.advance(0.3)
    assert bus.r("present_current") == 200
    assert abs(bus.r("present_velocity")) <= 1
    assert bus.w("goal_current", -200) == 0
    bus.emu.advance(0.001)  # before the light link spins up to the no-load speed
    assert bus.r("present_current") == -200 and bus.r("present_velocity") < 0


def test_velocity_mode_reaches_goal_velocity(bus: Bus) -> None:
    assert bus.w("operating_mode", 1) == 0
    assert bus.w("torque_enable", 1) == 0
    assert bus.w("goal_velocity", 50) == 0
    bus.emu.advance(1.0)
    assert abs(bus.r("present_velocity") - 50) <= 2


def test_pwm_mode_runs_at_the_datasheet_no_load_speed(bus: Bus) -> None:
    assert bus.w("operating_mode", 16) == 0
    assert bus.w("torque_enable", 1) == 0
    assert bus.w("goal_pwm", 885) == 0
    bus.emu.advance(1.0)
    no_load_units = XM.no_load_speed_rad_s / XM.velocity_unit_rad_s  # about 200
    assert 0.85 * no_load_units <= bus.r("present_velocity") <= no_load_units
    assert bus.r("present_pwm") == 885
    assert bus.w("pwm_limit", 400) == StatusError.ACCESS  # EEPROM, torque on
    assert bus.w("goal_pwm", -442) == 0
    bus.emu.advance(1.0)
    assert -0.55 * no_load_units <= bus.r("present_velocity") <= -0.4 * no_load_units


def test_extended_position_mode_goes_multi_turn(bus: Bus) -> None:
    assert bus.w("operating_mode", 4) == 0
    start = bus.torque_on_at_present()
    assert bus.w("goal_position", start + 2 * 4096) == 0
    bus.emu.advance(3.5)
    assert abs(bus.r("present_position") - (start + 2 * 4096)) <= 3
    assert bus.emu.joint_position_rad(1) == pytest.approx(4 * math.pi, abs=0.01)


def test_drive_mode_reverse_and_homing_offset(bus: Bus) -> None:
    bus.emu.world.q_rad[0] = 0.5
    forward = bus.r("present_position")
    assert forward == round(2048 + 0.5 / XM.radians_per_tick)
    assert bus.w("drive_mode", 1) == 0
    assert bus.r("present_position") == round(2048 - 0.5 / XM.radians_per_tick)
    assert bus.w("homing_offset", 1000) == 0
    assert bus.r("present_position") == round(2048 - 0.5 / XM.radians_per_tick) + 1000
    # goals are in the same frame: a larger goal turns the shaft the other way
    start = bus.torque_on_at_present()
    assert bus.w("goal_position", start + 300) == 0
    bus.emu.advance(1.0)
    assert abs(bus.r("present_position") - (start + 300)) <= 2
    assert bus.emu.joint_position_rad(1) == pytest.approx(0.5 - 300 * XM.radians_per_tick, abs=3e-3)


def test_bus_watchdog_trips_stops_and_locks_goals(bus: Bus) -> None:
    start = bus.torque_on_at_present()
    assert bus.w("bus_watchdog", 5) == 0  # 100 ms
    assert bus.w("goal_position", start + 1500) == 0
    bus.emu.advance(0.08)
    assert bus.r("bus_watchdog") == 5  # this read is communication, too
    bus.emu.advance(0.3)  # silence: trips 100 ms in
    assert bus.r("bus_watchdog") == -1
    stopped = bus.r("present_position")
    assert start < stopped < start + 1500 - 300
    bus.emu.advance(0.5)
    assert abs(bus.r("present_position") - stopped) <= 5  # holds where it stopped
    assert bus.w("goal_position", start) == StatusError.DATA_RANGE
    assert bus.w("goal_current", 0) == StatusError.DATA_RANGE
    assert bus.w("bus_watchdog", 3) == StatusError.DATA_RANGE  # clear first
    assert bus.w("bus_watchdog", 0) == 0
    assert bus.w("goal_position", start) == 0
    bus.emu.advance(1.0)
    assert abs(bus.r("present_position") - start) <= 2


def test_sustained_stall_latches_overload_until_reboot(bus: Bus) -> None:
    start = bus.torque_on_at_present()
    assert bus.w("goal_position", start + 1500) == 0
    bus.emu.set_external_torque(1, -XM.stall_torque_n_m)  # the motor cannot win: near stall
    bus.emu.advance(2.0)
    assert bus.r("hardware_error_status") == 0 and bus.r("torque_enable") == 1
    assert bus.r("present_current") * XM_CURRENT_UNIT_A > 0.8 * XM.stall_current_a
    bus.emu.advance(1.5)
    value, _res, err = bus.ph.read1ByteTxRx(bus.port, 1, A["hardware_error_status"])
    assert value == 0x20 and err & 0x80
    assert bus.r("torque_enable") == 0 and bus.r("present_current") == 0
    assert bus.r("present_temperature") > 25
    assert bus.ph.reboot(bus.port, 1)[0] == COMM_SUCCESS
    assert bus.r("hardware_error_status") == 0


def test_present_values_tick_voltage_temperature(bus: Bus) -> None:
    t0 = bus.r("realtime_tick")
    bus.emu.advance(0.25)
    assert bus.r("realtime_tick") - t0 == 250
    assert bus.r("present_input_voltage") == 120
    assert bus.r("present_temperature") == 25
    bus.emu.set_supply_voltage(1, 9.0)  # below Min Voltage Limit 9.5 V; not in Shutdown 52
    assert bus.r("present_input_voltage") == 90 and bus.r("hardware_error_status") == 0
    assert bus.w("shutdown", 53) == 0
    bus.emu.set_supply_voltage(1, 9.0)
    assert bus.r("hardware_error_status") == 0x01


def test_gains_are_read_from_the_control_table(bus: Bus) -> None:
    kp, ki, kd = si_gains(XM, 800, 0, 0)
    assert kp == pytest.approx(800 / 128 * 0.00269 / XM.radians_per_tick)
    assert 10.0 < kp < 12.0 and ki == 0 and kd == 0
    assert bus.emu.physics.edge.kp[0] == pytest.approx(kp)
    assert bus.w("position_p_gain", 1600) == 0
    assert bus.w("position_d_gain", 160) == 0
    assert bus.emu.physics.edge.kp[0] == pytest.approx(2 * kp)
    assert bus.emu.physics.edge.kd[0] == pytest.approx(si_gains(XM, 0, 0, 160)[2])
    xl = get_model("XL430-W250")
    assert si_gains(xl, 640, 0, 0)[0] == pytest.approx(5 * xl.stall_current_a / 885 / xl.radians_per_tick)


class ThreeJointWorld(LinkWorld):
    """Any object with the World protocol will do; this one counts its steps."""

    def __init__(self) -> None:
        super().__init__(3, inertia_kg_m2=2e-3, damping_n_m_s_per_rad=0.1)
        self.steps = 0

    def step(self, motor_torque_n_m: np.ndarray, dt_s: float, damping_n_m_s_per_rad=None) -> None:
        self.steps += 1
        super().step(motor_torque_n_m, dt_s, damping_n_m_s_per_rad)


def test_world_object_and_joint_index_mapping() -> None:
    world = ThreeJointWorld()
    specs = [ServoSpec(dxl_id=5, joint_index=2), ServoSpec(dxl_id=6, model="XL330-M288", joint_index=0)]
    with Emulator(specs, world=world, baud_rate_bps=BAUD, clock="manual", edge_rate_hz=1000.0) as emu:
        b = Bus(emu)
        emu.set_external_torque(5, 0.2)
        emu.advance(0.1)
        assert world.steps == 100
        assert world.q_rad[2] > 0 and world.q_rad[0] == 0 and world.q_rad[1] == 0
        assert b.r("present_position", 5) > 2048 and b.r("present_position", 6) == 2048
        assert b.ph.ping(b.port, 6)[0] == 1200
        start = b.torque_on_at_present(6)
        assert b.w("goal_position", start - 400, 6) == 0
        emu.advance(1.0)
        assert abs(b.r("present_position", 6) - (start - 400)) <= 3
        assert world.q_rad[0] == pytest.approx(-400 * XM.radians_per_tick, abs=5e-3)
        b.port.closePort()


def test_realtime_clock_moves_the_servo_and_bounds_catch_up() -> None:
    with Emulator([ServoSpec(dxl_id=1)], baud_rate_bps=BAUD, max_catchup_s=0.05) as emu:
        b = Bus(emu)
        start = b.torque_on_at_present()
        assert b.w("goal_position", start + 300) == 0
        deadline = time.monotonic() + 5.0
        while abs(b.r("present_position") - (start + 300)) > 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert abs(b.r("present_position") - (start + 300)) <= 2
        assert emu.time_s > 0.1
        with emu._lock:  # pretend the process stalled for 10 s
            emu._wall0 -= 10.0
            t_before = emu.time_s
        b.r("present_position")
        assert emu.stats["skipped_steps"] >= 9.0 * 2000
        assert emu.time_s - t_before < 1.0
        b.port.closePort()


def test_profile_velocity_and_acceleration_shape_the_goal(bus: Bus) -> None:
    start = bus.torque_on_at_present()
    assert bus.w("profile_velocity", 20) == 0  # 20 x 0.229 rev/min = 0.48 rad/s
    assert bus.w("profile_acceleration", 10) == 0  # 10 x 214.577 rev/min^2 = 3.7 rad/s^2
    assert bus.w("goal_position", start + 400) == 0
    bus.emu.advance(0.05)
    v_early = bus.r("velocity_trajectory")
    assert 0 < v_early < 20  # still accelerating
    assert bus.r("moving_status") & 2  # profile ongoing
    bus.emu.advance(0.5)
    assert bus.r("velocity_trajectory") == 20  # cruising at Profile Velocity
    p1 = bus.r("position_trajectory")
    bus.emu.advance(0.1)
    per_s = (bus.r("position_trajectory") - p1) / 0.1
    assert per_s == pytest.approx(20 * XM.velocity_unit_rad_s / XM.radians_per_tick, rel=0.05)
    bus.emu.advance(1.5)
    assert bus.r("position_trajectory") == start + 400 and bus.r("velocity_trajectory") == 0
    assert not bus.r("moving_status") & 2
    assert abs(bus.r("present_position") - (start + 400)) <= 2


def test_single_link_world_obstacle_raises_present_current() -> None:
    """The physics helper's SingleLinkWorld behind the bus: pushing into the obstacle
    shows up in Present Current, the signal IGBT gates on."""
    from agents.sim.single_link import SingleLinkWorld
    from agents.sim.world_config import SingleLinkConfig

    world = SingleLinkWorld(SingleLinkConfig(obstacle_rad=0.2))
    with Emulator([ServoSpec(dxl_id=1)], world=world, baud_rate_bps=BAUD, clock="manual") as emu:
        b = Bus(emu)
        start = b.torque_on_at_present()
        assert b.w("goal_position", start + 100) == 0  # 0.15 rad: short of the obstacle
        emu.advance(0.5)
        free = abs(b.r("present_current"))
        assert free <= 5
        assert b.w("goal_position", start + 300) == 0  # 0.46 rad: behind the obstacle
        emu.advance(0.5)
        blocked = b.r("present_current")
        assert blocked > 100
        assert world.q_rad[0] < 0.25 and world.contact_torque_n_m()[0] < 0
        b.port.closePort()


def test_position_mode_clamps_a_stale_goal_to_new_limits(bus: Bus) -> None:
    assert bus.w("torque_enable", 1) == 0
    assert bus.w("goal_position", 3000) == 0
    bus.emu.advance(1.5)
    assert bus.w("torque_enable", 0) == 0
    assert bus.w("max_position_limit", 2500) == 0  # the servo now stands out of range
    assert bus.w("torque_enable", 1) == 0  # Goal := Present (3000), clamped to 2500
    bus.emu.advance(1.5)
    assert abs(bus.r("present_position") - 2500) <= 2
    assert bus.w("goal_position", 2600) == StatusError.DATA_LIMIT


def test_locked_holds_the_realtime_physics_still() -> None:
    with Emulator([ServoSpec(dxl_id=1)], baud_rate_bps=BAUD) as emu:
        time.sleep(0.02)
        with emu.locked() as world:
            t0, q0 = emu.time_s, world.q_rad.copy()
            time.sleep(0.05)  # the serving thread cannot step meanwhile
            assert emu.time_s == t0 and np.array_equal(world.q_rad, q0)
        deadline = time.monotonic() + 5.0
        while emu.time_s <= t0 and time.monotonic() < deadline:
            time.sleep(0.005)
        assert emu.time_s > t0  # and it catches up afterwards


def test_a_shadow_servo_doubles_the_joints_torque() -> None:
    """Two emulated joints with the same goal current: the doubled one balances twice the load."""
    specs = [ServoSpec(dxl_id=1), ServoSpec(dxl_id=2, servos=2)]
    with Emulator(specs, baud_rate_bps=BAUD, clock="manual") as emu:
        b = Bus(emu)
        tau = 200 * XM_CURRENT_UNIT_A * XM.torque_constant_n_m_per_a
        for i in (1, 2):
            assert b.w("operating_mode", 0, i) == 0
            assert b.w("torque_enable", 1, i) == 0
            assert b.w("goal_current", 200, i) == 0
            emu.set_external_torque(i, -2 * tau)  # twice what one servo makes at 200 units
        emu.advance(0.3)
        assert abs(b.r("present_velocity", 2)) <= 1  # doubled: balanced
        assert b.r("present_velocity", 1) < -10  # single: pushed back
        b.port.closePort()


def test_a_light_link_at_factory_gains_holds_still_at_500_hz() -> None:
    """Koch's shoulder_pan: an XL430-W250 at its factory D gain on 0.3 g*m^2, edge step 2 ms.
    Its back-EMF and D term act on the end-of-step speed (implicit): with them explicit
    (D dt / J > 2) the link chattered at full PWM while it seemed to stand still."""
    world = SingleLinkWorld(SingleLinkConfig(link_inertia_kg_m2=1.0e-4, rotor_inertia_kg_m2=2.0e-4))
    with Emulator(
        [ServoSpec(dxl_id=1, model="XL430-W250")], world=world, baud_rate_bps=BAUD, clock="manual", edge_rate_hz=500.0
    ) as emu:
        b = Bus(emu)
        assert b.r("position_d_gain") == 4000  # the factory value (same address as the XM430's)
        start = b.torque_on_at_present()
        assert b.w("goal_position", start + 50) == 0
        emu.advance(1.0)
        assert abs(b.r("present_position") - (start + 50)) <= 3
        speeds, loads = [], []
        for _ in range(20):
            emu.advance(0.01)
            speeds.append(abs(world.dq_rad_s[0]))
            loads.append(abs(b.r("present_current")))  # address 126: Present Load on an XL430
        assert max(speeds) < 0.01, f"the link chatters: up to {max(speeds):.2f} rad/s"
        assert max(loads) < 20, f"present load up to {max(loads) / 10:.1f} % while holding still"
        b.port.closePort()


def test_a_current_past_the_register_reads_at_its_end_and_the_bus_keeps_answering(bus: Bus) -> None:
    # A link teleported deep into a stiff obstacle can ask for more than Present Current's 2 bytes
    # hold; the register saturates (it used to raise struct.error and silence the bus).
    ph = bus.emu.physics
    ph.current_a[:] = 1e4 * XM_CURRENT_UNIT_A * 10  # far past 32767 units
    ph.invalidate_present()
    assert bus.r("present_current") == 32767
    ph.current_a[:] = -1e6
    ph.invalidate_present()
    assert bus.r("present_current") == -32767
    assert bus.r("present_position") is not None  # still serving
