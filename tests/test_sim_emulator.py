"""The emulator through the real dynamixel-sdk over a real pty: every instruction and error path."""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from sim_port import SimPort

from agents.dynamixel.table import STATUS_ALERT_BIT, StatusError, get_model
from agents.errors import ConfigError, IgbtError
from agents.sim.emulator import Emulator, ServoSpec

BAUD = 1_000_000
XM = get_model("XM430-W350")
A = {name: r.address for name, r in XM.registers.items()}


def sync(port: PortHandler, ph: PacketHandler) -> None:
    """Packets are served in order: a ping's answer means every earlier write was executed."""
    assert ph.ping(port, 1)[1] == COMM_SUCCESS


@pytest.fixture
def bus() -> Iterator[tuple[Emulator, PortHandler, PacketHandler]]:
    emu = Emulator([ServoSpec(dxl_id=i) for i in (1, 2, 3)], baud_rate_bps=BAUD, clock="manual")
    with emu:
        port = SimPort(emu.port_path)
        assert port.openPort() and port.setBaudRate(BAUD)
        yield emu, port, PacketHandler(2.0)
        port.closePort()


def test_ping_and_unknown_id(bus) -> None:
    emu, port, ph = bus
    assert ph.ping(port, 2) == (1020, COMM_SUCCESS, 0)
    assert ph.ping(port, 9)[1] == COMM_RX_TIMEOUT
    assert emu.read_register(2, "firmware_version") == XM.default_firmware


def test_broadcast_ping_answers_every_servo(bus) -> None:
    _emu, port, ph = bus
    found, result = ph.broadcastPing(port)
    assert result == COMM_SUCCESS
    assert found == {i: [1020, XM.default_firmware] for i in (1, 2, 3)}


def test_read_write_round_trip_all_sizes_and_signs(bus) -> None:
    emu, port, ph = bus
    assert ph.write4ByteTxRx(port, 1, A["homing_offset"], (-1234) & 0xFFFFFFFF) == (COMM_SUCCESS, 0)
    value, res, err = ph.read4ByteTxRx(port, 1, A["homing_offset"])
    assert (res, err) == (COMM_SUCCESS, 0) and value == (-1234) & 0xFFFFFFFF
    assert emu.read_register(1, "homing_offset") == -1234
    assert ph.write2ByteTxRx(port, 1, A["position_p_gain"], 640) == (COMM_SUCCESS, 0)
    assert ph.read2ByteTxRx(port, 1, A["position_p_gain"]) == (640, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, A["led"], 1) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, A["led"]) == (1, COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 2, A["led"]) == (0, COMM_SUCCESS, 0)
    # a read across several registers and a gap (65..67) returns the raw table
    data, res, err = ph.readTxRx(port, 1, 64, 5)
    assert (res, err) == (COMM_SUCCESS, 0) and list(data) == [0, 1, 0, 0, 2]


def test_factory_defaults_over_the_wire(bus) -> None:
    _, port, ph = bus
    assert ph.read1ByteTxRx(port, 3, A["operating_mode"])[0] == 3
    assert ph.read1ByteTxRx(port, 3, A["return_delay_time"])[0] == 250
    assert ph.read2ByteTxRx(port, 3, A["current_limit"])[0] == 1193
    assert ph.read2ByteTxRx(port, 3, A["position_p_gain"])[0] == 800
    assert ph.read2ByteTxRx(port, 3, A["model_number"])[0] == 1020
    assert ph.read4ByteTxRx(port, 3, A["present_position"])[0] == 2048


def test_access_errors(bus) -> None:
    _, port, ph = bus
    # read-only register
    assert ph.write4ByteTxRx(port, 1, A["present_position"], 5) == (COMM_SUCCESS, StatusError.ACCESS)
    assert ph.write2ByteTxRx(port, 1, A["model_number"], 5) == (COMM_SUCCESS, StatusError.ACCESS)
    # an address that belongs to no register
    assert ph.write1ByteTxRx(port, 1, 66, 1) == (COMM_SUCCESS, StatusError.ACCESS)
    # EEPROM while torque is on
    assert ph.write1ByteTxRx(port, 1, A["torque_enable"], 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, A["operating_mode"], 5) == (COMM_SUCCESS, StatusError.ACCESS)
    assert ph.read1ByteTxRx(port, 1, A["operating_mode"])[0] == 3
    assert ph.write1ByteTxRx(port, 1, A["torque_enable"], 0) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, A["operating_mode"], 5) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, A["operating_mode"])[0] == 5
    # reading past the end of the control table
    assert ph.readTxRx(port, 1, 660, 4)[2] == StatusError.ACCESS


def test_data_length_and_range_errors(bus) -> None:
    emu, port, ph = bus
    assert ph.write2ByteTxRx(port, 1, A["goal_position"], 100) == (COMM_SUCCESS, StatusError.DATA_LENGTH)
    assert ph.write1ByteTxRx(port, 1, A["goal_position"] + 1, 1) == (COMM_SUCCESS, StatusError.DATA_LENGTH)
    assert ph.write1ByteTxRx(port, 1, A["operating_mode"], 2) == (COMM_SUCCESS, StatusError.DATA_RANGE)
    assert ph.write1ByteTxRx(port, 1, A["id"], 253) == (COMM_SUCCESS, StatusError.DATA_RANGE)
    assert ph.write1ByteTxRx(port, 1, A["baud_rate"], 8) == (COMM_SUCCESS, StatusError.DATA_RANGE)
    assert ph.write2ByteTxRx(port, 1, A["pwm_limit"], 886) == (COMM_SUCCESS, StatusError.DATA_RANGE)
    assert ph.write1ByteTxRx(port, 1, A["status_return_level"], 3) == (COMM_SUCCESS, StatusError.DATA_RANGE)
    # a rejected write changes nothing
    assert emu.read_register(1, "operating_mode") == 3 and emu.read_register(1, "id") == 1


def test_data_limit_errors_follow_the_limit_registers(bus) -> None:
    emu, port, ph = bus
    assert ph.write2ByteTxRx(port, 1, A["goal_current"], 1194) == (COMM_SUCCESS, StatusError.DATA_LIMIT)
    assert ph.write2ByteTxRx(port, 1, A["current_limit"], 500) == (COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 1, A["goal_current"], 501) == (COMM_SUCCESS, StatusError.DATA_LIMIT)
    assert ph.write2ByteTxRx(port, 1, A["goal_current"], (-500) & 0xFFFF) == (COMM_SUCCESS, 0)
    assert emu.read_register(1, "goal_current") == -500
    assert ph.write2ByteTxRx(port, 1, A["pwm_limit"], 300) == (COMM_SUCCESS, 0)
    assert ph.write2ByteTxRx(port, 1, A["goal_pwm"], 301) == (COMM_SUCCESS, StatusError.DATA_LIMIT)
    assert ph.write4ByteTxRx(port, 1, A["goal_velocity"], 201) == (COMM_SUCCESS, StatusError.DATA_LIMIT)
    assert ph.write4ByteTxRx(port, 1, A["goal_velocity"], 200) == (COMM_SUCCESS, 0)
    # Goal Position is limited by Min/Max Position Limit in position mode only
    assert ph.write4ByteTxRx(port, 1, A["max_position_limit"], 3000) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, A["goal_position"], 3001) == (COMM_SUCCESS, StatusError.DATA_LIMIT)
    assert ph.write4ByteTxRx(port, 1, A["goal_position"], 3000) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, A["operating_mode"], 4) == (COMM_SUCCESS, 0)
    assert ph.write4ByteTxRx(port, 1, A["goal_position"], 10000) == (COMM_SUCCESS, 0)


def test_models_without_current_sensing_reject_current_modes() -> None:
    with Emulator([ServoSpec(dxl_id=1, model="XL430-W250")], baud_rate_bps=BAUD, clock="manual") as emu:
        port = SimPort(emu.port_path)
        assert port.openPort() and port.setBaudRate(BAUD)
        ph = PacketHandler(2.0)
        xl = get_model("XL430-W250")
        assert ph.ping(port, 1)[0] == 1060
        assert ph.write1ByteTxRx(port, 1, 11, 5) == (COMM_SUCCESS, StatusError.DATA_RANGE)
        assert ph.write1ByteTxRx(port, 1, 11, 16) == (COMM_SUCCESS, 0)
        assert ph.write2ByteTxRx(port, 1, 102, 0)[1] == StatusError.ACCESS  # no Goal Current
        assert ph.read2ByteTxRx(port, 1, xl.reg("present_load").address) == (0, COMM_SUCCESS, 0)
        port.closePort()


def test_reg_write_then_action(bus) -> None:
    emu, port, ph = bus
    assert ph.regWriteTxRx(port, 2, A["goal_velocity"], 4, [100, 0, 0, 0]) == (COMM_SUCCESS, 0)
    assert emu.read_register(2, "goal_velocity") == 0
    assert ph.read1ByteTxRx(port, 2, A["registered_instruction"])[0] == 1
    # the SDK does not wait for Action's status (a unicast Action is answered): let it arrive,
    # so the next transaction's clearPort() drops it instead of mistaking it for its answer
    assert ph.action(port, 2) == COMM_SUCCESS
    time.sleep(0.05)
    assert ph.read4ByteTxRx(port, 2, A["goal_velocity"])[0] == 100
    assert ph.read1ByteTxRx(port, 2, A["registered_instruction"])[0] == 0
    # broadcast action runs every registered write
    assert ph.regWriteTxRx(port, 1, A["led"], 1, [1]) == (COMM_SUCCESS, 0)
    assert ph.regWriteTxRx(port, 3, A["led"], 1, [1]) == (COMM_SUCCESS, 0)
    assert ph.action(port, 0xFE) == COMM_SUCCESS  # broadcast: no answer
    assert [ph.read1ByteTxRx(port, i, A["led"])[0] for i in (1, 2, 3)] == [1, 0, 1]
    # a reg write that would fail is refused at once
    assert ph.regWriteTxRx(port, 1, A["operating_mode"], 1, [2]) == (COMM_SUCCESS, StatusError.DATA_RANGE)


def test_factory_reset_options(bus) -> None:
    emu, port, ph = bus
    for i in (1, 2):
        assert ph.write2ByteTxRx(port, i, A["position_p_gain"], 100) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 3, A["return_delay_time"], 0) == (COMM_SUCCESS, 0)
    # 0x02: everything but ID and baud rate
    assert ph.factoryReset(port, 3, 0x02) == (COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 3, A["return_delay_time"]) == (250, COMM_SUCCESS, 0)
    assert emu.read_register(3, "baud_rate") == 3
    # broadcast with 0xFF is refused by the firmware (nothing happens)
    ph.factoryReset(port, 0xFE, 0xFF)
    assert ph.read2ByteTxRx(port, 1, A["position_p_gain"]) == (100, COMM_SUCCESS, 0)
    assert ph.factoryReset(port, 2, 0x07) == (COMM_SUCCESS, StatusError.DATA_RANGE)
    # 0x01: everything but the ID, so the baud rate is back to 57600
    assert ph.factoryReset(port, 2, 0x01) == (COMM_SUCCESS, 0)
    assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
    assert port.setBaudRate(57600)
    assert ph.read2ByteTxRx(port, 2, A["position_p_gain"]) == (800, COMM_SUCCESS, 0)
    assert port.setBaudRate(BAUD)
    # 0xFF on one servo resets the ID to 1 as well
    assert ph.write1ByteTxRx(port, 1, A["id"], 7) == (COMM_SUCCESS, 0)
    assert ph.factoryReset(port, 7, 0xFF) == (COMM_SUCCESS, 0)
    assert port.setBaudRate(57600)
    assert ph.read2ByteTxRx(port, 1, A["position_p_gain"]) == (800, COMM_SUCCESS, 0)
    assert ph.ping(port, 7)[1] == COMM_RX_TIMEOUT


def test_id_and_baud_changes_take_effect_after_the_answer(bus) -> None:
    _emu, port, ph = bus
    assert ph.write1ByteTxRx(port, 3, A["id"], 9) == (COMM_SUCCESS, 0)  # answered by ID 3
    assert ph.ping(port, 3)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 9) == (1020, COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 9, A["baud_rate"], 2) == (COMM_SUCCESS, 0)
    assert ph.ping(port, 9)[1] == COMM_RX_TIMEOUT  # it now listens at 115200
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    assert port.setBaudRate(115200)
    assert ph.ping(port, 9) == (1020, COMM_SUCCESS, 0)
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT


def test_reboot_clears_hardware_error_and_torque(bus) -> None:
    emu, port, ph = bus
    assert ph.write1ByteTxRx(port, 1, A["torque_enable"], 1) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, A["led"], 1) == (COMM_SUCCESS, 0)
    emu.faults.overload(1)
    value, res, err = ph.read1ByteTxRx(port, 1, A["hardware_error_status"])
    assert (value, res) == (0x20, COMM_SUCCESS) and err == STATUS_ALERT_BIT
    assert ph.read1ByteTxRx(port, 1, A["torque_enable"])[0] == 0
    # torque cannot be enabled while the error is latched
    assert ph.write1ByteTxRx(port, 1, A["torque_enable"], 1) == (COMM_SUCCESS, STATUS_ALERT_BIT)
    assert ph.read1ByteTxRx(port, 1, A["torque_enable"])[0] == 0
    assert ph.ping(port, 1) == (1020, COMM_SUCCESS, STATUS_ALERT_BIT)
    assert ph.reboot(port, 1) == (COMM_SUCCESS, STATUS_ALERT_BIT)
    assert ph.read1ByteTxRx(port, 1, A["hardware_error_status"]) == (0, COMM_SUCCESS, 0)
    assert ph.read1ByteTxRx(port, 1, A["led"])[0] == 0  # RAM back to defaults
    assert ph.write1ByteTxRx(port, 1, A["torque_enable"], 1) == (COMM_SUCCESS, 0)


def test_clear_multi_turn(bus) -> None:
    emu, port, ph = bus
    assert ph.write1ByteTxRx(port, 1, A["operating_mode"], 4) == (COMM_SUCCESS, 0)
    emu.world.q_rad[0] = 2 * 3.141592653589793 * 2 + 0.1  # two and a bit turns
    pos = ph.read4ByteTxRx(port, 1, A["present_position"])[0]
    assert pos > 4096 * 2
    assert ph.clearMultiTurn(port, 1) == (COMM_SUCCESS, 0)
    assert 0 <= ph.read4ByteTxRx(port, 1, A["present_position"])[0] < 4096


def test_sync_read_write_and_fast_sync_read(bus) -> None:
    emu, port, ph = bus
    sw = GroupSyncWrite(port, ph, A["goal_position"], 4)
    for i, goal in ((1, 1000), (2, 2000), (3, 3000)):
        assert sw.addParam(i, goal.to_bytes(4, "little"))
    assert sw.txPacket() == COMM_SUCCESS
    sync(port, ph)
    assert [emu.read_register(i, "goal_position") for i in (1, 2, 3)] == [1000, 2000, 3000]
    sr = GroupSyncRead(port, ph, A["goal_position"], 4)
    for i in (1, 2, 3):
        sr.addParam(i)
    assert sr.txRxPacket() == COMM_SUCCESS
    assert [sr.getData(i, A["goal_position"], 4) for i in (1, 2, 3)] == [1000, 2000, 3000]
    sr2 = GroupSyncRead(port, ph, A["present_current"], 10)
    for i in (3, 1):
        sr2.addParam(i)
    assert sr2.fastSyncRead() == COMM_SUCCESS
    assert sr2.getData(3, A["present_position"], 4) == 2048
    assert sr2.getData(1, A["present_velocity"], 4) == 0
    # a sync write with an invalid value for one servo leaves that servo unchanged
    sw.clearParam()
    sw.addParam(1, (5000).to_bytes(4, "little"))
    sw.addParam(2, (2100).to_bytes(4, "little"))
    assert sw.txPacket() == COMM_SUCCESS
    sync(port, ph)
    assert [emu.read_register(i, "goal_position") for i in (1, 2)] == [1000, 2100]


def test_fast_sync_read_needs_a_recent_firmware(bus) -> None:
    emu, port, ph = bus
    emu.write_register(2, "firmware_version", XM.fast_sync_read_min_firmware - 1)
    sr = GroupSyncRead(port, ph, A["present_position"], 4)
    for i in (1, 2):
        sr.addParam(i)
    # ID 2 stays silent, the combined answer holds ID 1 only; dynamixel-sdk 4.1.0 then
    # fails with IndexError inside fastSyncReadRxPacket (it does not check the length)
    try:
        result = sr.fastSyncRead()
    except IndexError:
        result = None
    assert result != COMM_SUCCESS
    assert sr.txRxPacket() == COMM_SUCCESS  # plain Sync Read still works
    assert ph.ping(port, 2) == (1020, COMM_SUCCESS, 0) and ph.ping(port, 2)[0] == 1020
    emu.write_register(2, "firmware_version", XM.fast_sync_read_min_firmware)
    assert sr.fastSyncRead() == COMM_SUCCESS


def test_bulk_read_write_and_fast_bulk_read(bus) -> None:
    emu, port, ph = bus
    bw = GroupBulkWrite(port, ph)
    assert bw.addParam(1, A["goal_position"], 4, list((1500).to_bytes(4, "little")))
    assert bw.addParam(2, A["led"], 1, [1])
    assert bw.txPacket() == COMM_SUCCESS
    sync(port, ph)
    assert emu.read_register(1, "goal_position") == 1500 and emu.read_register(2, "led") == 1
    br = GroupBulkRead(port, ph)
    assert br.addParam(1, A["goal_position"], 4)
    assert br.addParam(2, A["led"], 1)
    assert br.addParam(3, A["present_temperature"], 1)
    assert br.txRxPacket() == COMM_SUCCESS
    assert br.getData(1, A["goal_position"], 4) == 1500
    assert br.getData(2, A["led"], 1) == 1
    assert br.getData(3, A["present_temperature"], 1) == 25
    assert br.fastBulkRead() == COMM_SUCCESS
    assert br.getData(1, A["goal_position"], 4) == 1500 and br.getData(2, A["led"], 1) == 1


def test_broadcast_write_reaches_every_servo(bus) -> None:
    _emu, port, ph = bus
    assert ph.write1ByteTxOnly(port, 0xFE, A["led"], 1) == COMM_SUCCESS
    assert [ph.read1ByteTxRx(port, i, A["led"])[0] for i in (1, 2, 3)] == [1, 1, 1]
    assert ph.write1ByteTxRx(port, 0xFE, A["led"], 0) == (COMM_SUCCESS, 0)  # SDK does not wait
    assert [ph.read1ByteTxRx(port, i, A["led"])[0] for i in (1, 2, 3)] == [0, 0, 0]


def test_indirect_address_maps_reads_and_writes(bus) -> None:
    emu, port, ph = bus
    # Indirect Data 1..4 -> Goal Position (116..119), 5 -> LED (65)
    for k, target in enumerate((116, 117, 118, 119, 65)):
        assert ph.write2ByteTxRx(port, 1, A["indirect_address_1"] + 2 * k, target) == (COMM_SUCCESS, 0)
    assert ph.writeTxRx(port, 1, A["indirect_data_1"], 5, [0x10, 0x08, 0, 0, 1]) == (COMM_SUCCESS, 0)
    assert emu.read_register(1, "goal_position") == 0x0810 and emu.read_register(1, "led") == 1
    data, res, err = ph.readTxRx(port, 1, A["indirect_data_1"], 5)
    assert (res, err) == (COMM_SUCCESS, 0) and list(data) == [0x10, 0x08, 0, 0, 1]
    assert ph.write2ByteTxRx(port, 1, A["indirect_address_6"], 132) == (COMM_SUCCESS, 0)
    assert ph.write1ByteTxRx(port, 1, A["indirect_data_6"], 1) == (COMM_SUCCESS, StatusError.ACCESS)


def test_constructor_errors_say_what_to_do() -> None:
    with pytest.raises(ConfigError, match="duplicate Dynamixel IDs"):
        Emulator([ServoSpec(dxl_id=1), ServoSpec(dxl_id=1)])
    with pytest.raises(ConfigError, match="valid: \\[9600"):
        Emulator([ServoSpec(dxl_id=1)], baud_rate_bps=12345)
    with pytest.raises(ConfigError, match="does not support 4500000"):
        Emulator([ServoSpec(dxl_id=1, model="XL330-M288")], baud_rate_bps=4_500_000)
    with pytest.raises(IgbtError, match="known models"):
        Emulator([ServoSpec(dxl_id=1, model="AX-12")])
    emu = Emulator([ServoSpec(dxl_id=1)])
    with pytest.raises(IgbtError, match="not running"):
        _ = emu.port_path
    with pytest.raises(IgbtError, match="IDs: \\[1\\]"):
        emu.read_register(5, "id")
    with pytest.raises(IgbtError, match="clock='manual'"):
        emu.advance(0.1)
    emu.stop()  # idempotent before start
    emu.start()
    emu.start()
    emu.stop()
    emu.stop()
