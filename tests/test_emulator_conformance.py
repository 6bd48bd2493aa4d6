"""Register and instruction semantics of the emulator checked against the ROBOTIS e-Manual.

The rows of the conformance table in docs/emulator.md that no other test covers: torque-on
and power-on behaviour, the resets of an Operating Mode change (per model family), Clear
while moving, Control Table Backup (not emulated). Every test drives the emulator through
the real dynamixel-sdk over its pty, on the manual clock (deterministic).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler
from dynamixel_sdk.protocol2_packet_handler import PKT_ID, PKT_INSTRUCTION, PKT_LENGTH_H, PKT_LENGTH_L, PKT_PARAMETER0
from sim_port import SimPort

from agents.dynamixel.table import StatusError, get_model
from agents.sim.emulator import Emulator, ServoSpec

BAUD = 1_000_000
TURN = 2.0 * math.pi


class Client:
    """dynamixel-sdk on the emulator's pty; registers by name for the model of the servo."""

    def __init__(self, emu: Emulator, model: str) -> None:
        self.emu = emu
        self.model = get_model(model)
        self.port = SimPort(emu.port_path)
        assert self.port.openPort() and self.port.setBaudRate(BAUD)
        self.ph = PacketHandler(2.0)

    def w(self, name: str, value: int, dxl_id: int = 1) -> int:
        r = self.model.reg(name)
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}[r.size]
        res, err = fn(self.port, dxl_id, r.address, value & ((1 << (8 * r.size)) - 1))
        assert res == COMM_SUCCESS
        return err

    def r(self, name: str, dxl_id: int = 1) -> int:
        r = self.model.reg(name)
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[r.size]
        value, res, err = fn(self.port, dxl_id, r.address)
        assert res == COMM_SUCCESS and err == 0
        bits = 8 * r.size
        return value - (1 << bits) if r.signed and value >= 1 << (bits - 1) else value

    def r_any(self, name: str, dxl_id: int = 1) -> int:
        """Read whatever the error byte (the alert bit while a hardware error is latched)."""
        value, res, _ = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}[
            self.model.reg(name).size
        ](self.port, dxl_id, self.model.reg(name).address)
        assert res == COMM_SUCCESS
        return value

    def close(self) -> None:
        self.port.closePort()


def _client(model: str) -> Iterator[Client]:
    with Emulator([ServoSpec(dxl_id=1, model=model)], baud_rate_bps=BAUD, clock="manual") as emu:
        c = Client(emu, model)
        yield c
        c.close()


@pytest.fixture
def xm() -> Iterator[Client]:
    yield from _client("XM430-W350")


@pytest.fixture(params=["XM430-W350", "XL330-M288", "XL430-W250"])
def any_family(request) -> Iterator[Client]:
    yield from _client(request.param)


def _move_by_hand(c: Client, rad: float) -> None:
    """Turn the horn with the torque off (the world is held still while we do)."""
    with c.emu.locked() as world:
        world.q_rad[0] = rad
    c.emu.physics.invalidate_present()


# ---- torque on, power-on values ------------------------------------------------------------
def test_power_on_goal_position_reads_present_position(any_family: Client) -> None:
    c = any_family
    assert c.r("torque_enable") == 0
    assert c.r("goal_position") == c.r("present_position") == 2048
    assert c.r("goal_pwm") == c.r("pwm_limit") == 885
    if c.model.has("goal_current"):
        assert c.r("goal_current") == c.r("current_limit")


def test_torque_on_without_a_goal_write_holds_where_the_servo_is(any_family: Client) -> None:
    """LeRobot's KochFollower.connect(): mode written, torque on, no goal written."""
    c = any_family
    _move_by_hand(c, 0.8)  # moved since power-on
    present = c.r("present_position")
    assert abs(present - (2048 + 0.8 / c.model.radians_per_tick)) <= 1
    assert c.w("operating_mode", 4) == 0  # extended position, as Koch's joints
    assert c.w("torque_enable", 1) == 0
    assert c.r("goal_position") == present
    c.emu.advance(1.0)
    assert abs(c.r("present_position") - present) <= 2


def test_torque_on_in_position_mode_holds_within_one_turn(xm: Client) -> None:
    _move_by_hand(xm, TURN + 0.5)  # a turn and a bit, torque off
    assert xm.w("torque_enable", 1) == 0
    goal = xm.r("goal_position")
    assert 0 <= goal < 4096 and goal == xm.r("present_position")
    xm.emu.advance(1.0)
    assert xm.emu.joint_position_rad(1) == pytest.approx(TURN + 0.5, abs=0.01)


def test_a_goal_written_before_torque_on_is_replaced_by_present_position(xm: Client) -> None:
    assert xm.w("goal_position", 3000) == 0
    assert xm.w("torque_enable", 1) == 0
    assert xm.r("goal_position") == 2048
    # a goal written with the torque on is the goal
    assert xm.w("goal_position", 2300) == 0
    xm.emu.advance(1.0)
    assert abs(xm.r("present_position") - 2300) <= 2


def test_reboot_and_factory_reset_power_on_goal_position_at_present(xm: Client) -> None:
    _move_by_hand(xm, 0.5)
    present = xm.r("present_position")
    assert xm.ph.reboot(xm.port, 1) == (COMM_SUCCESS, 0)
    assert xm.r("goal_position") == present
    _move_by_hand(xm, -0.3)
    present = xm.r("present_position")
    assert xm.ph.factoryReset(xm.port, 1, 0x02) == (COMM_SUCCESS, 0)
    assert xm.r("goal_position") == present and xm.r("goal_current") == 1193


# ---- Operating Mode change -------------------------------------------------------------------
def _dirty(c: Client) -> None:
    """Change everything a mode change resets (torque off)."""
    for name in (
        "velocity_i_gain",
        "velocity_p_gain",
        "position_d_gain",
        "position_i_gain",
        "position_p_gain",
        "feedforward_2nd_gain",
        "feedforward_1st_gain",
    ):
        assert c.w(name, 123) == 0
    assert c.w("profile_acceleration", 50) == 0
    assert c.w("profile_velocity", 60) == 0
    assert c.w("goal_pwm", 100) == 0
    if c.model.has("goal_current"):
        assert c.w("goal_current", 0) == 0


def test_operating_mode_change_resets_goals_profiles_and_gains(any_family: Client) -> None:
    c = any_family
    m = c.model
    assert c.w("pwm_limit", 600) == 0
    _dirty(c)
    assert c.w("operating_mode", 16 if not m.has("goal_current") else 5) == 0
    assert c.r("profile_acceleration") == c.r("profile_velocity") == 0
    assert c.r("goal_pwm") == 600  # Goal PWM := PWM Limit
    if m.has("goal_current"):
        assert c.r("goal_current") == c.r("current_limit")  # Goal Current := Current Limit
    for name in (
        "velocity_i_gain",
        "velocity_p_gain",
        "position_d_gain",
        "position_i_gain",
        "position_p_gain",
        "feedforward_2nd_gain",
        "feedforward_1st_gain",
    ):
        assert c.r(name) == m.reg(name).default, name
    assert c.r("pwm_limit") == 600  # limits in EEPROM stay as written


def test_writing_the_same_operating_mode_resets_nothing(xm: Client) -> None:
    _dirty(xm)
    assert xm.w("operating_mode", 3) == 0  # already 3: no change
    assert xm.r("position_p_gain") == 123 and xm.r("profile_velocity") == 60
    assert xm.r("goal_pwm") == 100 and xm.r("goal_current") == 0


def test_current_based_position_gripper_moves_after_the_mode_change(xm: Client) -> None:
    """LeRobot's Koch gripper: Goal Current left at 0 from before, then mode 5, torque on, a goal."""
    assert xm.w("goal_current", 0) == 0
    assert xm.w("operating_mode", 5) == 0
    assert xm.w("torque_enable", 1) == 0
    assert xm.w("goal_position", 2048 + 600) == 0
    xm.emu.advance(1.5)
    assert abs(xm.r("present_position") - (2048 + 600)) <= 3


# ---- Clear -----------------------------------------------------------------------------------
def test_clear_while_moving_fails_and_keeps_the_position(xm: Client) -> None:
    assert xm.w("operating_mode", 4) == 0
    assert xm.w("torque_enable", 1) == 0
    assert xm.w("goal_position", 2048 + 2 * 4096 + 300) == 0  # two turns and a bit
    xm.emu.advance(0.3)
    assert xm.r("moving") == 1
    before = xm.r("present_position")
    assert xm.ph.clearMultiTurn(xm.port, 1) == (COMM_SUCCESS, StatusError.RESULT_FAIL)
    after = xm.r("present_position")
    assert after >= before  # not wrapped into one turn
    xm.emu.advance(5.0)  # arrived and stopped
    assert xm.r("moving") == 0 and xm.r("present_position") > 2 * 4096
    assert xm.ph.clearMultiTurn(xm.port, 1) == (COMM_SUCCESS, 0)
    assert 0 <= xm.r("present_position") < 4096


def test_clear_fails_while_the_horn_is_turned_with_the_torque_off(xm: Client) -> None:
    assert xm.w("operating_mode", 4) == 0
    xm.emu.set_external_torque(1, 0.05)  # a hand spins the free horn
    xm.emu.advance(0.3)
    assert xm.r("moving") == 1 and xm.r("torque_enable") == 0
    assert xm.ph.clearMultiTurn(xm.port, 1) == (COMM_SUCCESS, StatusError.RESULT_FAIL)


# ---- not emulated ----------------------------------------------------------------------------
def test_control_table_backup_is_not_emulated_and_answers_instruction_error(xm: Client) -> None:
    """Control Table Backup (0x20) with its fixed 'CTRL' parameters: an unknown instruction here."""
    tx = [0] * 15
    tx[PKT_ID] = 1
    tx[PKT_LENGTH_L], tx[PKT_LENGTH_H] = 8, 0
    tx[PKT_INSTRUCTION] = 0x20
    tx[PKT_PARAMETER0 : PKT_PARAMETER0 + 5] = [0x01, 0x43, 0x54, 0x52, 0x4C]
    _, res, err = xm.ph.txRxPacket(xm.port, tx)
    assert (res, err) == (COMM_SUCCESS, StatusError.INSTRUCTION)
    assert xm.r("backup_ready") == 0


# ---- Shutdown ---------------------------------------------------------------------------------
def test_shutdown_latches_only_the_errors_its_bits_select(xm: Client) -> None:
    """Overload with its Shutdown bit cleared: no latch, the torque stays on; with it set: latched."""
    assert xm.w("shutdown", 52 & ~0x20) == 0  # factory bits without Overload
    assert xm.w("torque_enable", 1) == 0
    assert xm.w("goal_position", 2048 + 1500) == 0
    xm.emu.set_external_torque(1, -xm.model.stall_torque_n_m)
    xm.emu.advance(4.0)  # past the 3 s overload time
    assert xm.r("hardware_error_status") == 0 and xm.r("torque_enable") == 1
    assert xm.w("torque_enable", 0) == 0
    assert xm.w("shutdown", 52) == 0
    assert xm.w("torque_enable", 1) == 0
    assert xm.w("goal_position", 2048 + 1500) == 0
    xm.emu.advance(4.0)
    value, res, err = xm.ph.read1ByteTxRx(xm.port, 1, xm.model.reg("hardware_error_status").address)
    assert (value, res) == (0x20, COMM_SUCCESS) and err & 0x80
    assert xm.r_any("torque_enable") == 0
