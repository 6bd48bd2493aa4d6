"""Tests of the motor table (agents/dynamixel/table.py)."""

from __future__ import annotations

import itertools
import math

import pytest

from agents.dynamixel.table import (
    BAUD_RATES,
    MODELS,
    STATUS_ALERT_BIT,
    HardwareError,
    StatusError,
    get_model,
    model_by_number,
)
from agents.errors import IgbtError

REQUIRED = ["XM430-W350", "XM430-W210", "XM540-W270", "XL430-W250", "XL330-M288", "XL330-M077", "XC330-T288"]


def test_all_required_models_present_with_model_numbers() -> None:
    numbers = {name: MODELS[name].model_number for name in REQUIRED}
    assert numbers == {
        "XM430-W350": 1020,
        "XM430-W210": 1030,
        "XM540-W270": 1120,
        "XL430-W250": 1060,
        "XL330-M288": 1200,
        "XL330-M077": 1190,
        "XC330-T288": 1220,
    }


@pytest.mark.parametrize("name", REQUIRED)
def test_feedback_block_126_to_135(name: str) -> None:
    m = MODELS[name]
    at = {r.address: r for r in m.registers.values()}
    cur = at[126]
    assert cur.name == ("present_current" if m.measures_current else "present_load")
    assert (cur.size, cur.signed, cur.access) == (2, True, "R")
    assert (at[128].name, at[128].size, at[128].signed) == ("present_velocity", 4, True)
    assert (at[132].name, at[132].size, at[132].signed) == ("present_position", 4, True)
    # the block is contiguous: 126 + 2 + 4 + 4 = 136
    assert cur.address + cur.size == at[128].address
    assert at[128].address + 4 == at[132].address


@pytest.mark.parametrize("name", REQUIRED)
def test_registers_do_not_overlap_and_areas_match_addresses(name: str) -> None:
    regs = sorted(MODELS[name].registers.values(), key=lambda r: r.address)
    for a, b in itertools.pairwise(regs):
        assert a.address + a.size <= b.address, (a, b)
    for r in regs:
        assert r.area == ("EEPROM" if r.address < 64 else "RAM")
        assert r.size in (1, 2, 4)
        assert r.access in ("R", "RW")
        if r.minimum is not None and r.maximum is not None:
            assert r.minimum <= r.maximum
            if r.access == "RW":
                assert r.minimum <= r.default <= r.maximum, r


@pytest.mark.parametrize("name", REQUIRED)
def test_factory_defaults(name: str) -> None:
    m = MODELS[name]
    d = {n: r.default for n, r in m.registers.items()}
    assert d["id"] == 1
    assert d["baud_rate"] == 1 and BAUD_RATES[d["baud_rate"]] == 57_600
    assert d["return_delay_time"] == 250
    assert d["operating_mode"] == 3
    assert d["status_return_level"] == 2
    assert d["pwm_limit"] == 885
    assert d["max_position_limit"] == 4095 and d["min_position_limit"] == 0
    assert d["torque_enable"] == 0
    assert d["shutdown"] & int(HardwareError.OVERLOAD)
    assert d["model_number"] == m.model_number


def test_core_addresses_xm430() -> None:
    m = get_model("XM430-W350")
    expect = {
        "operating_mode": (11, 1),
        "homing_offset": (20, 4),
        "current_limit": (38, 2),
        "torque_enable": (64, 1),
        "hardware_error_status": (70, 1),
        "position_d_gain": (80, 2),
        "position_i_gain": (82, 2),
        "position_p_gain": (84, 2),
        "bus_watchdog": (98, 1),
        "goal_pwm": (100, 2),
        "goal_current": (102, 2),
        "goal_velocity": (104, 4),
        "goal_position": (116, 4),
        "realtime_tick": (120, 2),
        "moving": (122, 1),
        "present_pwm": (124, 2),
        "present_input_voltage": (144, 2),
        "present_temperature": (146, 1),
    }
    for name, (addr, size) in expect.items():
        r = m.reg(name)
        assert (r.address, r.size) == (addr, size), name
    assert m.reg("current_limit").default == 1193
    assert m.reg("position_p_gain").default == 800
    assert m.reg("velocity_limit").default == 200
    assert m.reg("indirect_address_1").default == 224 and m.reg("indirect_data_56").address == 661


def test_model_specific_defaults() -> None:
    assert get_model("XM540-W270").reg("current_limit").default == 2047
    assert get_model("XL330-M288").reg("current_limit").default == 1750
    assert get_model("XC330-T288").reg("current_limit").default == 910
    assert get_model("XL430-W250").reg("position_p_gain").default == 640
    assert get_model("XL430-W250").reg("position_d_gain").default == 4000
    assert get_model("XL330-M288").reg("position_p_gain").default == 400
    assert get_model("XL330-M288").reg("baud_rate").maximum == 6
    assert get_model("XM430-W350").reg("baud_rate").maximum == 7


def test_units() -> None:
    xm, xl330, xl430 = get_model("XM430-W350"), get_model("XL330-M288"), get_model("XL430-W250")
    assert xm.current_unit_a == pytest.approx(0.00269)
    assert get_model("XM540-W270").current_unit_a == pytest.approx(0.00269)
    assert xl330.current_unit_a == pytest.approx(0.001)
    assert get_model("XC330-T288").current_unit_a == pytest.approx(0.001)
    assert xl430.current_unit_a is None and not xl430.measures_current
    assert xl430.load_unit_percent == pytest.approx(0.1)
    assert xm.load_unit_percent is None and xm.measures_current
    assert not xl430.has("goal_current") and not xl430.has("current_limit")
    assert xm.velocity_unit_rad_s == pytest.approx(0.229 * 2 * math.pi / 60)
    assert xm.pwm_unit_percent == pytest.approx(0.113) and xm.pwm_max_raw == 885
    assert xm.position_ticks_per_rev == 4096 and xm.position_zero_tick == 2048
    assert xm.radians_per_tick == pytest.approx(2 * math.pi / 4096)


@pytest.mark.parametrize("name", REQUIRED)
def test_electromechanical_figures_consistent(name: str) -> None:
    m = MODELS[name]
    assert m.torque_constant_n_m_per_a == pytest.approx(m.stall_torque_n_m / m.stall_current_a)
    assert 0.1 < m.torque_constant_n_m_per_a < 3.0
    assert m.no_load_speed_rad_s > 0 and m.nominal_voltage_v > 0
    assert m.default_firmware >= m.fast_sync_read_min_firmware


def test_xm430_w350_datasheet_figures() -> None:
    m = get_model("XM430-W350")
    assert m.stall_torque_n_m == pytest.approx(4.1)
    assert m.stall_current_a == pytest.approx(2.3)
    assert m.torque_constant_n_m_per_a == pytest.approx(4.1 / 2.3)
    assert m.no_load_speed_rad_s == pytest.approx(46 * 2 * math.pi / 60)


def test_lookups_and_their_errors() -> None:
    assert get_model("xm430-w350") is MODELS["XM430-W350"]
    assert model_by_number(1190).name == "XL330-M077"
    with pytest.raises(IgbtError, match=r"known models: .*XM430-W350"):
        get_model("AX-12A")
    with pytest.raises(IgbtError, match="1020 \\(XM430-W350\\)"):
        model_by_number(12)
    with pytest.raises(IgbtError, match=r"XL430-W250 has no register 'goal_current'.*present_load"):
        get_model("XL430-W250").reg("goal_current")
    reg = get_model("XM430-W350").register_at(116)
    assert reg is not None and reg.name == "goal_position"
    assert get_model("XM430-W350").register_at(117) is None


def test_error_enums_and_baud_table() -> None:
    assert int(HardwareError.OVERLOAD) == 0x20 and int(HardwareError.INPUT_VOLTAGE) == 0x01
    assert int(HardwareError.ELECTRICAL_SHOCK) == 0x10 and int(HardwareError.MOTOR_ENCODER) == 0x08
    assert int(HardwareError.OVERHEATING) == 0x04
    assert [int(e) for e in StatusError] == [1, 2, 3, 4, 5, 6, 7]
    assert StatusError.ACCESS.name == "ACCESS" and STATUS_ALERT_BIT == 0x80
    assert BAUD_RATES == {
        0: 9600,
        1: 57600,
        2: 115200,
        3: 1_000_000,
        4: 2_000_000,
        5: 3_000_000,
        6: 4_000_000,
        7: 4_500_000,
    }
