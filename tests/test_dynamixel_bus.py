"""The bus driver over the real dynamixel-sdk against the emulator on a real pty."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from agents.dynamixel.bus import DynamixelBus
from agents.dynamixel.config import BusConfig, ErrorBudget, JointConfig
from agents.dynamixel.errors import (
    BaudRateError,
    BusCommunicationError,
    ErrorBudgetExceeded,
    MotorMismatchError,
    PortBusyError,
    PortNotFoundError,
)
from agents.dynamixel.modes import OperatingMode
from agents.dynamixel.table import HardwareError, get_model
from agents.errors import ConfigError, IgbtError
from agents.sim.emulator import Emulator, ServoSpec

XM = "XM430-W350"


def _emu(models=(XM, XM), baud=57600, **kw) -> Emulator:
    servos = [ServoSpec(dxl_id=k + 1, model=m, joint_index=k) for k, m in enumerate(models)]
    return Emulator(servos, world=None, baud_rate_bps=baud, **kw)


def _config(port: str, models=(XM, XM), baud=57600, **kw) -> BusConfig:
    joints = tuple(JointConfig(name=f"j{k + 1}", dxl_id=k + 1, model=m) for k, m in enumerate(models))
    return BusConfig(port=port, joints=joints, baud_rate_bps=baud, **kw)


def _wait_until(predicate, timeout_s: float = 3.0) -> bool:
    """Poll a condition (not a timing assertion: the deadline only bounds a hang)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@pytest.fixture
def emu():
    with _emu() as e:
        yield e


def test_read_returns_si_state_matching_the_emulators_registers(emu):
    with DynamixelBus(_config(emu.port_path)) as bus:
        state = bus.read()
        assert bus.fast_sync_read
        ticks = np.array([emu.read_register(i, "present_position") for i in (1, 2)])
        q_expected = (ticks - 2048) * 2 * math.pi / 4096
        assert state.q_rad == pytest.approx(q_expected, abs=0.01)
        assert state.q_rad.shape == (2,) and np.isfinite(state.current_a).all()
        assert np.isnan(state.load_percent).all()
        assert not state.alert.any()
        assert bus.current_limit_a == pytest.approx([1193 * 0.00269] * 2)


def test_offset_and_sign_apply_to_reads_and_goals(emu):
    joints = (
        JointConfig(name="a", dxl_id=1, model=XM, offset_rad=0.25, sign=-1),
        JointConfig(name="b", dxl_id=2, model=XM),
    )
    with DynamixelBus(BusConfig(port=emu.port_path, joints=joints)) as bus:
        raw = emu.read_register(1, "present_position")
        motor_rad = (raw - 2048) * 2 * math.pi / 4096
        assert bus.read().q_rad[0] == pytest.approx(-(motor_rad - 0.25), abs=0.01)
        bus.set_operating_mode(OperatingMode.POSITION)
        bus.write(q_rad=np.array([0.1, np.nan]))  # NaN keeps joint b's goal
        bus.read()  # barrier: the emulator handled the write
        expected_tick = round((-0.1 + 0.25) / (2 * math.pi / 4096) + 2048)
        assert emu.read_register(1, "goal_position") == expected_tick


def test_plain_sync_read_when_firmware_predates_fast_sync_read():
    with _emu() as emu:
        old = get_model(XM).fast_sync_read_min_firmware - 1
        emu.write_register(2, "firmware_version", old)
        with DynamixelBus(_config(emu.port_path)) as bus:
            assert not bus.fast_sync_read
            state = bus.read()
            assert np.isfinite(state.q_rad).all()


def test_load_instead_of_current_for_models_without_sensing():
    with _emu(models=(XM, "XL430-W250")) as emu, DynamixelBus(_config(emu.port_path, models=(XM, "XL430-W250"))) as bus:
        state = bus.read()
        assert math.isfinite(state.current_a[0]) and math.isnan(state.current_a[1])
        assert math.isnan(state.load_percent[0]) and math.isfinite(state.load_percent[1])
        with pytest.raises(IgbtError, match="no current control"):
            bus.set_operating_mode(OperatingMode.CURRENT, joints=["j2"])
        bus.set_operating_mode(OperatingMode.POSITION)
        # XL430 has no Goal Current: the driver must still land position on both motors.
        bus.write(q_rad=np.array([0.2, -0.2]), current_a=np.array([0.5, 0.5]))
        bus.read()
        assert emu.read_register(1, "goal_position") == bus.units.rad_to_ticks(np.array([0.2, 0]))[0]
        assert emu.read_register(2, "goal_position") == bus.units.rad_to_ticks(np.array([0, -0.2]))[1]


def test_safe_mode_change_sets_goal_to_present_before_torque_on(emu):
    emu.write_register(1, "goal_position", 3000)  # a stale goal far from where the horn is
    start = emu.read_register(1, "present_position")
    with DynamixelBus(_config(emu.port_path)) as bus:
        bus.set_operating_mode(OperatingMode.CURRENT_BASED_POSITION)
        assert emu.read_register(1, "operating_mode") == 5
        assert emu.read_register(1, "torque_enable") == 1
        assert abs(emu.read_register(1, "goal_position") - start) <= 2
        time.sleep(0.1)
        assert abs(emu.read_register(1, "present_position") - start) <= 10  # did not jump to 3000
        assert list(bus.operating_modes) == [OperatingMode.CURRENT_BASED_POSITION] * 2


def test_current_mode_zeroes_goal_current_and_goals_are_clamped(emu):
    emu.write_register(1, "current_limit", 500)
    with DynamixelBus(_config(emu.port_path)) as bus:
        emu.write_register(1, "goal_current", 300)
        bus.set_operating_mode(OperatingMode.CURRENT)
        assert emu.read_register(1, "goal_current") == 0
        before = bus.stats().transactions
        bus.write(current_a=np.array([10.0, -0.1]))
        assert bus.stats().transactions == before + 1  # one Sync Write
        bus.read()
        assert emu.read_register(1, "goal_current") == 500  # clamped to Current Limit read at connect
        assert emu.read_register(2, "goal_current") == round(-0.1 / 0.00269)
        bus.set_operating_mode(OperatingMode.PWM)
        assert emu.read_register(1, "goal_pwm") == 0
        bus.write(pwm_frac=np.array([2.0, 0.5]))
        bus.read()
        assert emu.read_register(1, "goal_pwm") == 885
        assert emu.read_register(2, "goal_pwm") == round(0.5 / 0.00113)


def test_position_goal_reaches_the_motor(emu):
    with DynamixelBus(_config(emu.port_path)) as bus:
        bus.set_operating_mode(OperatingMode.POSITION)
        bus.write(q_rad=np.array([0.5, -0.3]))
        assert _wait_until(lambda: np.allclose(bus.read().q_rad, [0.5, -0.3], atol=0.05))
        assert bus.goal_q_rad() == pytest.approx([0.5, -0.3], abs=1e-3)
        bus.write(q_rad=np.array([10.0, -10.0]))  # clamped to the joint limits
        # joint limits +-pi, then Max Position Limit 4095 in Position mode
        assert bus.goal_q_rad() == pytest.approx([math.pi, -math.pi], abs=2e-3)
        assert bus.goal_q_rad()[0] == pytest.approx((4095 - 2048) * 2 * math.pi / 4096)


def test_huge_finite_goals_clamp_to_the_limit_on_their_side(emu):
    """1e300 rad or A is finite, well-formed and hostile: it must land on its own limit, not wrap
    around int64 to the opposite one. Sign -1 joints clamp to the mirrored tick."""
    emu.write_register(1, "current_limit", 500)
    emu.write_register(2, "current_limit", 500)
    joints = (JointConfig(name="j1", dxl_id=1, model=XM), JointConfig(name="j2", dxl_id=2, model=XM, sign=-1))
    with DynamixelBus(BusConfig(port=emu.port_path, joints=joints, baud_rate_bps=57600)) as bus:
        bus.set_operating_mode(OperatingMode.POSITION)
        bus.write(q_rad=np.array([1e300, 1e300]))
        bus.read()
        assert emu.read_register(1, "goal_position") == 4095  # +pi, then Max Position Limit
        assert emu.read_register(2, "goal_position") == 0  # +pi on a sign -1 joint: motor at -pi
        bus.write(q_rad=np.array([-1e300, -1e300]))
        bus.read()
        assert emu.read_register(1, "goal_position") == 0
        assert emu.read_register(2, "goal_position") == 4095
        bus.write(q_rad=np.array([float("nan"), float("inf")]))  # not finite: both keep their goal
        bus.read()
        assert [emu.read_register(i, "goal_position") for i in (1, 2)] == [0, 4095]
        bus.set_operating_mode(OperatingMode.CURRENT)
        bus.write(current_a=np.array([1e300, -1e300]))
        bus.read()
        assert emu.read_register(1, "goal_current") == 500
        assert emu.read_register(2, "goal_current") == 500  # -1e300 A on a sign -1 joint: +limit


def test_dropped_and_corrupted_replies_are_retried_and_counted(emu):
    with DynamixelBus(_config(emu.port_path)) as bus:
        bus.read()
        emu.faults.drop_next(1)
        bus.read()
        emu.faults.corrupt_next(1)
        bus.read()
        stats = bus.stats()
        assert "IDs [1]" in stats.last_error or "IDs [1, 2]" in stats.last_error
        assert stats.timeouts == 1 and stats.corrupt == 1 and stats.retries == 2
        assert stats.errors_in_window == 2 and stats.failures == 0


def test_plain_sync_read_retries_a_dropped_reply():
    with _emu() as emu, DynamixelBus(_config(emu.port_path, use_fast_sync_read=False)) as bus:
        emu.faults.drop_next(1, dxl_id=2)
        bus.read()
        assert bus.stats().timeouts == 1


def test_retries_exhausted_raise_typed_error_naming_port_and_ids(emu):
    cfg = _config(emu.port_path, error_budget=ErrorBudget(retries_per_tick=1))
    with DynamixelBus(cfg) as bus:
        emu.faults.drop_next(4)  # both motors' answers, twice (first try + one retry)
        with pytest.raises(BusCommunicationError) as err:
            bus.read()
        assert emu.port_path in str(err.value) and err.value.ids == [1, 2]
        assert "There is no status packet" in err.value.result_text
        assert "igbt emulate" in str(err.value) and "igbt scan" not in str(err.value)  # a pty: emulated
        bus.read()  # the bus recovers
        assert bus.stats().failures == 1


def test_rolling_error_budget_exceeded(emu):
    cfg = _config(emu.port_path, error_budget=ErrorBudget(retries_per_tick=5, max_errors_in_window=2, window_s=30.0))
    with DynamixelBus(cfg) as bus:
        emu.faults.corrupt_next(1)
        bus.read()
        emu.faults.corrupt_next(1)
        bus.read()
        emu.faults.corrupt_next(1)
        with pytest.raises(ErrorBudgetExceeded, match="error budget"):
            bus.read()


def test_unplug_raises_typed_error_and_replug_recovers(emu):
    with DynamixelBus(_config(emu.port_path, error_budget=ErrorBudget(retries_per_tick=1))) as bus:
        emu.faults.unplug()
        with pytest.raises(BusCommunicationError, match=emu.port_path):
            bus.read()
        emu.faults.replug()
        assert np.isfinite(bus.read().q_rad).all()


def test_vanished_device_raises_typed_error():
    emu = _emu()
    emu.start()
    bus = DynamixelBus(_config(emu.port_path))
    bus.connect()
    bus.read()
    emu.stop()  # the pty goes away, like a USB adapter pulled out
    with pytest.raises(BusCommunicationError, match="did its `igbt emulate` exit"):
        bus.read()
    bus.close()  # still closes cleanly
    assert not bus.connected


@pytest.mark.slow
def test_missing_and_wrong_motors_are_listed_with_the_port(emu):
    joints = (
        JointConfig(name="j1", dxl_id=1, model="XL330-M288"),
        JointConfig(name="j2", dxl_id=2, model=XM),
        JointConfig(name="j7", dxl_id=7, model=XM),
    )
    with pytest.raises(MotorMismatchError) as err:
        DynamixelBus(BusConfig(port=emu.port_path, joints=joints, ping_retries=0)).connect()
    text = str(err.value)
    assert emu.port_path in text and "ID 7" in text and "XM430-W350 (model number 1020)" in text
    assert "igbt emulate" in text and "igbt scan" not in text  # a pty: an emulated bus
    assert err.value.missing == [7] and err.value.wrong == [1]


@pytest.mark.slow
def test_firmware_below_the_configured_minimum_is_refused(emu):
    joints = (JointConfig(name="j1", dxl_id=1, model=XM, min_firmware=250),)
    with pytest.raises(MotorMismatchError, match="firmware"):
        DynamixelBus(BusConfig(port=emu.port_path, joints=joints)).connect()


def test_wrong_baud_names_the_rate_that_answers(emu):
    with pytest.raises(BaudRateError) as err:
        DynamixelBus(_config(emu.port_path, baud=1_000_000, ping_retries=0)).connect()
    assert "57600" in str(err.value) and err.value.answering_bps == {57600: [1, 2]}


def test_missing_device_and_busy_port_messages(emu):
    with pytest.raises(PortNotFoundError, match="does not exist"):
        DynamixelBus(_config("/dev/ttyUSB_nonexistent_9")).connect()
    with DynamixelBus(_config(emu.port_path)), pytest.raises(PortBusyError, match="in use by another process"):
        DynamixelBus(_config(emu.port_path)).connect()


def test_watchdog_armed_and_cleared_on_close(emu):
    bus = DynamixelBus(_config(emu.port_path, watchdog_ms=100))
    with bus:
        assert emu.read_register(1, "bus_watchdog") == 5  # 100 ms in 20 ms units
        assert emu.read_register(2, "bus_watchdog") == 5
    assert emu.read_register(1, "bus_watchdog") == 0


def test_watchdog_trip_detected_and_cleared(emu):
    with DynamixelBus(_config(emu.port_path, watchdog_ms=40)) as bus:
        bus.set_operating_mode(OperatingMode.POSITION)  # the watchdog runs while torque is on
        time.sleep(0.2)  # the loop "stalls" past 40 ms
        assert bus.watchdog_tripped().all()
        bus.arm_watchdog()
        assert not bus.watchdog_tripped().any()
        assert emu.read_register(1, "bus_watchdog") == 2


def test_frozen_motor_is_named_in_the_error(emu):
    with DynamixelBus(_config(emu.port_path, error_budget=ErrorBudget(retries_per_tick=1))) as bus:
        emu.faults.freeze(2)
        with pytest.raises(BusCommunicationError) as err:
            bus.read()
        assert err.value.ids == [2] and "IDs [2]" in str(err.value)
        emu.faults.unfreeze(2)
        bus.read()


def test_hardware_error_decoded_and_cleared_by_reboot(emu):
    with DynamixelBus(_config(emu.port_path)) as bus:
        bus.set_operating_mode(OperatingMode.POSITION)
        emu.faults.overload(2)
        state = bus.read()
        assert state.alert.tolist() == [False, True]
        faults = bus.hardware_faults()
        assert [(f.dxl_id, f.name) for f in faults] == [(2, "overload")]
        assert "reboot" in faults[0].fix
        assert bus.hardware_error_status()[1] & HardwareError.OVERLOAD
        bus.reboot([2])
        assert bus.hardware_faults() == []
        assert not bus.read().alert.any()
        assert bus.torque_enabled.tolist() == [True, False]  # a reboot leaves torque off


def test_close_is_idempotent_and_turns_torque_off(emu):
    bus = DynamixelBus(_config(emu.port_path))
    bus.connect()
    bus.set_operating_mode(OperatingMode.POSITION)
    assert emu.read_register(1, "torque_enable") == 1
    bus.close()
    bus.close()
    assert emu.read_register(1, "torque_enable") == 0
    with pytest.raises(IgbtError, match="not connected"):
        bus.read()
    assert bus.stats().transactions > 0
    bus.connect()  # the port was released
    bus.close(torque_off=False)


def test_configured_position_gains_are_written_at_connect_and_after_a_reboot(emu):
    joints = (
        JointConfig(name="j1", dxl_id=1, model=XM, position_p_gain=1500, position_d_gain=600),
        JointConfig(name="j2", dxl_id=2, model=XM),
    )
    factory_p = get_model(XM).reg("position_p_gain").default
    with DynamixelBus(BusConfig(port=emu.port_path, joints=joints)) as bus:
        assert bus.position_gains("j1") == {"position_p_gain": 1500, "position_i_gain": 0, "position_d_gain": 600}
        assert emu.read_register(2, "position_p_gain") == factory_p  # unset: left alone
        emu.write_register(1, "position_p_gain", factory_p)  # as a power cycle would
        emu.faults.overload(1)
        bus.reboot(["j1"])
        assert emu.read_register(1, "position_p_gain") == 1500
        assert emu.read_register(1, "position_d_gain") == 600


def test_position_gain_out_of_range_is_refused_naming_the_joint():
    with pytest.raises(ConfigError, match=r"joint 'j1': position_p_gain=20000 is outside 0..16383"):
        BusConfig(port="/dev/null", joints=(JointConfig(name="j1", dxl_id=1, model=XM, position_p_gain=20000),))
