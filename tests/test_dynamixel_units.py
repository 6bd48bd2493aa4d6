"""Raw <-> SI conversions of the bus driver (pure, no bus), plus hardware-error decoding and config checks."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from agents.dynamixel import hardware_errors
from agents.dynamixel.config import BusConfig, JointConfig
from agents.dynamixel.table import HardwareError, get_model
from agents.dynamixel.units import JointUnits, to_signed, to_unsigned
from agents.errors import ConfigError


def _units() -> JointUnits:
    joints = [
        JointConfig(name="base", dxl_id=1, model="XM430-W350"),
        JointConfig(name="elbow", dxl_id=2, model="XM430-W350", offset_rad=0.5, sign=-1),
        JointConfig(name="gripper", dxl_id=3, model="XL430-W250"),
        JointConfig(name="wrist", dxl_id=4, model="XL330-M288", min_rad=-1.0, max_rad=1.0),
    ]
    return JointUnits(joints)


def test_signed_decoding_of_16_and_32_bit_values():
    raw16 = np.array([0, 1, 0x7FFF, 0x8000, 0xFFFF])
    assert to_signed(raw16, 2).tolist() == [0, 1, 32767, -32768, -1]
    raw32 = np.array([0xFFFFFFFF, 0x80000000, 4095])
    assert to_signed(raw32, 4).tolist() == [-1, -(2**31), 4095]
    assert to_unsigned(np.array([-1, -2]), 2).tolist() == [0xFFFF, 0xFFFE]
    assert to_signed(to_unsigned(np.array([-123456]), 4), 4).tolist() == [-123456]


def test_ticks_to_rad_uses_zero_tick_offset_and_sign():
    u = _units()
    ticks = np.array([2048, 2048 + 1024, 3072, 2048])
    q = u.ticks_to_rad(ticks)
    assert q[0] == pytest.approx(0.0)
    assert q[1] == pytest.approx(-(math.pi / 2 - 0.5))  # sign -1, offset 0.5 rad
    assert q[2] == pytest.approx(math.pi / 2)
    back = u.rad_to_ticks(q)
    assert back.tolist() == ticks.tolist()


def test_rad_to_ticks_round_trip_is_within_half_a_tick():
    u = _units()
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(-3, 3, size=4)
        err = np.abs(u.ticks_to_rad(u.rad_to_ticks(q)) - q)
        assert np.all(err <= 0.5 * 2 * math.pi / 4096 + 1e-12)


def test_clamp_to_joint_limits():
    u = _units()
    q = u.clamp_rad(np.array([10.0, -10.0, 0.2, 3.0]))
    assert q.tolist() == pytest.approx([math.pi, -math.pi, 0.2, 1.0])


def test_velocity_units_are_0_229_rpm_signed():
    u = _units()
    dq = u.raw_to_rad_s(np.array([100, 100, -100, 0]))
    unit = 0.229 * 2 * math.pi / 60
    assert dq.tolist() == pytest.approx([100 * unit, -100 * unit, -100 * unit, 0.0])
    assert u.rad_s_to_raw(dq).tolist() == [100, 100, -100, 0]


def test_current_uses_each_models_unit_and_nan_without_sensing():
    u = _units()
    i = u.raw_to_current_a(np.array([1000, 1000, 1000, 1000]))
    assert i[0] == pytest.approx(2.69)
    assert i[1] == pytest.approx(-2.69)  # sign follows the joint direction
    assert math.isnan(i[2])  # XL430: no current sensing
    assert i[3] == pytest.approx(1.0)  # XL330: 1 mA units
    raw = u.current_a_to_raw(np.array([0.269, 0.269, 0.5, 0.5]))
    assert raw.tolist() == [100, -100, 0, 500]


def test_load_percent_only_for_models_reporting_load():
    u = _units()
    load = u.raw_to_load_percent(np.array([500, 500, -500, 500]))
    assert load[2] == pytest.approx(-50.0)
    assert np.isnan(load[[0, 1, 3]]).all()


def test_pwm_fraction_round_trip():
    u = _units()
    raw = u.pwm_frac_to_raw(np.array([1.0, 0.5, -0.5, 0.0]))
    assert raw[0] == round(1.0 / 0.00113)
    assert raw[1] == -round(0.5 / 0.00113)
    assert u.raw_to_pwm_frac(raw) == pytest.approx([1.0, 0.5, -0.5, 0.0], abs=1e-3)


def test_units_are_read_from_the_table():
    u = _units()
    m = get_model("XL330-M288")
    assert u.current_unit_a[3] == m.current_unit_a
    assert u.ticks_per_rev[3] == m.position_ticks_per_rev


def test_hardware_error_decoded_bit_by_bit_with_fixes():
    value = int(HardwareError.OVERLOAD | HardwareError.INPUT_VOLTAGE)
    flags = hardware_errors.decode(value)
    assert flags == [HardwareError.INPUT_VOLTAGE, HardwareError.OVERLOAD]
    faults = hardware_errors.faults("elbow", 2, value)
    assert [f.name for f in faults] == ["input voltage", "overload"]
    assert all("reboot" in f.fix for f in faults)
    text = hardware_errors.describe("elbow", 2, value)
    assert "ID 2" in text and "overload" in text and "supply" in text
    assert hardware_errors.short_names(0) == "-"
    assert hardware_errors.short_names(int(HardwareError.OVERHEATING)) == "overheating"
    every = sum(int(f) for f in HardwareError)
    assert len(hardware_errors.faults("j", 1, every)) == 5


def test_hardware_error_reserved_bits_are_reported():
    faults = hardware_errors.faults("j", 1, 0b10)  # bit 1 is reserved
    assert len(faults) == 1 and "unknown" in faults[0].name


def test_bus_config_decodes_from_toml_and_rejects_bad_values():
    text = b"""
port = "/dev/ttyUSB0"
baud_rate_bps = 1000000
watchdog_ms = 100
[[joints]]
name = "j1"
dxl_id = 1
model = "XM430-W350"
sign = -1
[[joints]]
name = "j2"
dxl_id = 2
model = "XL430-W250"
[error_budget]
retries_per_tick = 1
"""
    cfg = msgspec.toml.decode(text, type=BusConfig)
    assert cfg.joints[0].sign == -1 and cfg.error_budget.retries_per_tick == 1
    assert cfg.watchdog_ms == 100
    j = JointConfig(name="a", dxl_id=1, model="XM430-W350")
    with pytest.raises(ConfigError, match="more than one"):
        BusConfig(port="p", joints=(j, j))
    with pytest.raises(ConfigError, match="sign"):
        BusConfig(port="p", joints=(JointConfig(name="a", dxl_id=1, model="X", sign=2),))
    with pytest.raises(ConfigError, match="watchdog"):
        BusConfig(port="p", joints=(j,), watchdog_ms=5)
    with pytest.raises(msgspec.ValidationError):
        msgspec.toml.decode(b'port = "p"\njoints = []\nbaud = 1', type=BusConfig)


def test_a_joint_with_a_shadow_servo_reads_and_writes_the_joints_current():
    joints = [
        JointConfig(name="shoulder", dxl_id=2, model="XM540-W270", servos=2),
        JointConfig(name="wrist", dxl_id=7, model="XM540-W270"),
    ]
    u = JointUnits(joints)
    unit = get_model("XM540-W270").current_unit_a
    # The primary measures half of a doubled joint's current.
    assert u.raw_to_current_a(np.array([100, 100])) == pytest.approx([200 * unit, 100 * unit])
    assert u.current_a_to_raw(np.array([200 * unit, 200 * unit])).tolist() == [100, 200]


def test_servos_per_joint_out_of_range_names_the_joint():
    with pytest.raises(ConfigError, match=r"joint 'shoulder': servos=0"):
        BusConfig(port="/dev/null", joints=(JointConfig(name="shoulder", dxl_id=2, model="XM540-W270", servos=0),))
