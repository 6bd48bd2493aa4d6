"""Byte-exact wire tests: raw bytes on the pty, e-Manual example exchanges, faults, baud, levels.

Raw tests open the pty slave themselves (no SDK) to see every byte the emulator
sends; the rest use the real dynamixel-sdk.
"""

from __future__ import annotations

import math
import os
import select
import termios
import time
import tty
from collections.abc import Iterator

import pytest
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    PacketHandler,
    PortHandler,
)
from sim_port import SimPort

from agents.dynamixel.table import StatusError, get_model
from agents.sim.emulator import Emulator, ServoSpec
from agents.sim.protocol import Inst, build_instruction, build_status, crc16

H = bytes.fromhex
W210 = get_model("XM430-W210")


class RawPort:
    """The client end of the pty, raw, at a chosen baud."""

    def __init__(self, path: str, bps: int = 57600) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        attrs = termios.tcgetattr(self.fd)
        attrs[4] = attrs[5] = getattr(termios, f"B{bps}")
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)

    def xfer(self, data: bytes, expect: int | None = None, wait_s: float = 0.15) -> bytes:
        """Send ``data``; read until ``expect`` bytes arrived (or ``wait_s`` passed)."""
        os.write(self.fd, data)
        out = b""
        deadline = time.monotonic() + (2.0 if expect else wait_s)
        while time.monotonic() < deadline and (expect is None or len(out) < expect):
            r, _, _ = select.select([self.fd], [], [], 0.01)
            if r:
                out += os.read(self.fd, 4096)
        return out

    def sync(self, dxl_id: int = 1) -> None:
        """Packets are served in order: once a ping is answered, everything before it ran."""
        assert len(self.xfer(build_instruction(dxl_id, Inst.PING), 14)) == 14

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def manual_pair() -> Iterator[tuple[Emulator, RawPort]]:
    """Two XM430-W210 at firmware 38, as in the e-Manual's examples."""
    emu = Emulator([ServoSpec(dxl_id=1, model="XM430-W210"), ServoSpec(dxl_id=2, model="XM430-W210")], clock="manual")
    with emu:
        for i in (1, 2):
            emu.write_register(i, "firmware_version", 38)
        raw = RawPort(emu.port_path)
        yield emu, raw
        raw.close()


def set_present_position(emu: Emulator, dxl_id: int, ticks: int) -> None:
    emu.world.q_rad[emu.physics.joint[emu._index(dxl_id)]] = (ticks - 2048) * W210.radians_per_tick


def test_emanual_ping_and_broadcast_ping(manual_pair) -> None:
    _emu, raw = manual_pair
    assert raw.xfer(H("FF FF FD 00 01 03 00 01 19 4E"), 14) == H("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")
    both = raw.xfer(H("FF FF FD 00 FE 03 00 01 31 42"), 28)
    assert both == H("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D FF FF FD 00 02 07 00 55 00 06 04 26 6F 6D")


def test_emanual_read_write_reg_write_action(manual_pair) -> None:
    emu, raw = manual_pair
    set_present_position(emu, 1, 166)
    assert raw.xfer(H("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"), 15) == H(
        "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"
    )
    ok = H("FF FF FD 00 01 04 00 55 00 A1 0C")
    assert raw.xfer(H("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"), 11) == ok
    assert emu.read_register(1, "goal_position") == 512
    assert raw.xfer(H("FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E"), 11) == ok
    assert emu.read_register(1, "goal_velocity") == 0 and emu.read_register(1, "registered_instruction") == 1
    assert raw.xfer(H("FF FF FD 00 01 03 00 05 02 CE"), 11) == ok
    assert emu.read_register(1, "goal_velocity") == 200
    # Action without a pending Reg Write: instruction error
    assert raw.xfer(H("FF FF FD 00 01 03 00 05 02 CE"), 11) == build_status(1, StatusError.INSTRUCTION)


def test_emanual_factory_reset_reboot_clear(manual_pair) -> None:
    emu, raw = manual_pair
    ok = H("FF FF FD 00 01 04 00 55 00 A1 0C")
    emu.write_register(1, "position_p_gain", 10)
    assert raw.xfer(H("FF FF FD 00 01 04 00 06 01 A1 E6"), 11) == ok
    assert emu.read_register(1, "position_p_gain") == 800
    emu.write_register(1, "firmware_version", 38)
    emu.write_register(1, "led", 1)
    assert raw.xfer(H("FF FF FD 00 01 03 00 08 2F 4E"), 11) == ok
    assert emu.read_register(1, "led") == 0
    assert raw.xfer(H("FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC"), 11) == ok
    # a Clear with other parameters is refused
    assert raw.xfer(build_instruction(1, Inst.CLEAR, H("01 00 00 00 00")), 11) == build_status(
        1, StatusError.DATA_RANGE
    )


def test_emanual_sync_and_bulk_examples(manual_pair) -> None:
    emu, raw = manual_pair
    set_present_position(emu, 1, 166)
    set_present_position(emu, 2, 2079)
    assert raw.xfer(H("FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"), 30) == H(
        "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0 FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE"
    )
    assert raw.xfer(H("FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87")) == b""
    raw.sync()
    assert [emu.read_register(i, "goal_position") for i in (1, 2)] == [150, 170]
    emu.set_supply_voltage(1, 11.9)
    emu.physics.temperature_c[1] = 36.0
    assert raw.xfer(H("FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05"), 25) == H(
        "FF FF FD 00 01 06 00 55 00 77 00 C3 69 FF FF FD 00 02 05 00 55 00 24 8B A9"
    )
    assert raw.xfer(H("FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68")) == b""
    raw.sync()
    assert emu.read_register(1, "max_voltage_limit") == 160 and emu.read_register(2, "temperature_limit") == 80


def test_fast_sync_read_wire_format(manual_pair) -> None:
    emu, raw = manual_pair
    req = build_instruction(0xFE, Inst.FAST_SYNC_READ, H("84 00 04 00 02 01"))
    assert raw.xfer(req) == b""  # firmware 38 predates Fast Sync Read
    for i in (1, 2):
        emu.write_register(i, "firmware_version", W210.fast_sync_read_min_firmware)
    set_present_position(emu, 1, 166)
    set_present_position(emu, 2, 2079)
    got = raw.xfer(req, 8 + 2 * 8)
    assert got[:8] == H("FF FF FD 00 FE 11 00 55")
    assert got[8:14] == H("00 02 1F 08 00 00")  # answer order = request order
    assert got[14] | got[15] << 8 == crc16(got[:14])
    assert got[16:22] == H("00 01 A6 00 00 00")
    assert got[-2] | got[-1] << 8 == crc16(got[:-2])


def test_byte_stuffing_on_receive_and_send(manual_pair) -> None:
    emu, raw = manual_pair
    # Goal PWM = -1 (FF FF) and Goal Current = 253 (FD 00): the parameters contain FF FF FD
    pkt = build_instruction(1, Inst.WRITE, H("64 00 FF FF FD 00"))
    assert H("FF FF FD FD") in pkt[7:]
    assert raw.xfer(pkt, 11) == build_status(1, 0)
    assert emu.read_register(1, "goal_pwm") == -1 and emu.read_register(1, "goal_current") == 253
    got = raw.xfer(build_instruction(1, Inst.READ, H("64 00 04 00")), 16)
    assert got == build_status(1, 0, H("FF FF FD 00"))
    assert got[9:14] == H("FF FF FD FD 00") and got[5] == 1 + 1 + 5 + 2


def test_crc_instruction_and_length_errors(manual_pair) -> None:
    emu, raw = manual_pair
    bad = bytearray(build_instruction(1, Inst.WRITE, H("41 00 01")))
    bad[-2] ^= 0xFF
    assert raw.xfer(bytes(bad), 11) == build_status(1, StatusError.CRC)
    assert emu.read_register(1, "led") == 0
    bad_broadcast = bytearray(build_instruction(0xFE, Inst.WRITE, H("41 00 01")))
    bad_broadcast[-1] ^= 0xFF
    assert raw.xfer(bytes(bad_broadcast)) == b""
    assert raw.xfer(build_instruction(1, 0x77), 11) == build_status(1, StatusError.INSTRUCTION)
    assert raw.xfer(build_instruction(1, Inst.READ, H("84 00")), 11) == build_status(1, StatusError.DATA_LENGTH)
    assert raw.xfer(build_instruction(1, Inst.WRITE, H("41")), 11) == build_status(1, StatusError.DATA_LENGTH)
    # garbage between packets is skipped
    assert raw.xfer(b"\x00\xff\x13" + build_instruction(2, Inst.PING), 14)[4] == 2
    # no answer to a broadcast write, to a reboot of an absent ID, or to a read by broadcast
    assert raw.xfer(build_instruction(0xFE, Inst.WRITE, H("41 00 01"))) == b""
    assert raw.xfer(build_instruction(7, Inst.REBOOT)) == b""
    assert raw.xfer(build_instruction(0xFE, Inst.READ, H("41 00 01 00"))) == b""
    raw.sync()
    assert emu.read_register(2, "led") == 1


def test_status_return_levels(manual_pair) -> None:
    emu, raw = manual_pair
    led_on = build_instruction(1, Inst.WRITE, H("41 00 01"))
    read_led = build_instruction(1, Inst.READ, H("41 00 01 00"))
    emu.write_register(1, "status_return_level", 0)
    assert raw.xfer(build_instruction(1, Inst.PING), 14)[7] == Inst.STATUS
    assert raw.xfer(read_led) == b""
    assert raw.xfer(led_on) == b""
    raw.sync()
    assert emu.read_register(1, "led") == 1
    emu.write_register(1, "status_return_level", 1)
    assert raw.xfer(read_led, 12) == build_status(1, 0, b"\x01")
    assert raw.xfer(build_instruction(1, Inst.WRITE, H("41 00 00"))) == b""
    assert raw.xfer(build_instruction(0xFE, Inst.SYNC_READ, H("41 00 01 00 01")), 12) == build_status(1, 0, b"\x00")
    emu.write_register(1, "status_return_level", 2)
    assert raw.xfer(led_on, 11) == build_status(1, 0)


@pytest.fixture
def sdk_bus() -> Iterator[tuple[Emulator, PortHandler, PacketHandler]]:
    emu = Emulator([ServoSpec(dxl_id=i) for i in (1, 2, 3)], clock="manual")
    with emu:
        port = SimPort(emu.port_path)
        assert port.openPort() and port.setBaudRate(57600)
        yield emu, port, PacketHandler(2.0)
        port.closePort()


def test_client_at_the_wrong_baud_gets_nothing(sdk_bus) -> None:
    emu, port, ph = sdk_bus
    assert port.setBaudRate(115200)
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert emu.stats["ignored_wrong_baud"] >= 1
    assert port.setBaudRate(57600)
    assert ph.ping(port, 1)[1] == COMM_SUCCESS


def test_fault_drop_and_corrupt(sdk_bus) -> None:
    emu, port, ph = sdk_bus
    emu.faults.drop_next(2)
    assert ph.ping(port, 1)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 3)[1] == COMM_SUCCESS
    emu.faults.drop_next(1, dxl_id=2)
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    sr = GroupSyncRead(port, ph, 132, 4)
    for i in (1, 2, 3):
        sr.addParam(i)
    assert sr.txRxPacket() == COMM_RX_TIMEOUT
    assert sr.txRxPacket() == COMM_SUCCESS
    emu.faults.corrupt_next(1)
    assert ph.read4ByteTxRx(port, 1, 132)[1] == COMM_RX_CORRUPT
    assert ph.read4ByteTxRx(port, 1, 132) == (2048, COMM_SUCCESS, 0)
    emu.faults.corrupt_next(1, dxl_id=3)
    assert sr.fastSyncRead() == COMM_RX_CORRUPT
    assert sr.fastSyncRead() == COMM_SUCCESS
    assert emu.faults.dropped == 3 and emu.faults.corrupted == 2


def test_fault_unplug_replug_and_power_cycle(sdk_bus) -> None:
    emu, port, ph = sdk_bus
    assert ph.write1ByteTxRx(port, 2, 64, 1) == (COMM_SUCCESS, 0)
    emu.faults.unplug()
    assert ph.ping(port, 2)[1] == COMM_RX_TIMEOUT
    assert ph.write1ByteTxRx(port, 2, 65, 1)[0] == COMM_RX_TIMEOUT
    assert emu.read_register(2, "led") == 0  # not executed either
    emu.faults.replug()
    assert ph.read1ByteTxRx(port, 2, 64) == (1, COMM_SUCCESS, 0)  # RAM kept
    emu.faults.unplug()
    emu.faults.replug(power_cycle=True)
    assert ph.read1ByteTxRx(port, 2, 64) == (0, COMM_SUCCESS, 0)  # torque off after power cycle


def test_fault_freeze_and_overload(sdk_bus) -> None:
    emu, port, ph = sdk_bus
    emu.faults.freeze(3)
    assert ph.ping(port, 3)[1] == COMM_RX_TIMEOUT
    assert ph.ping(port, 1)[1] == COMM_SUCCESS
    assert sorted(ph.broadcastPing(port)[0]) == [1, 2]
    emu.faults.unfreeze(3)
    assert ph.ping(port, 3)[1] == COMM_SUCCESS
    emu.faults.overload(1)
    assert ph.read1ByteTxRx(port, 1, 70) == (0x20, COMM_SUCCESS, 0x80)
    assert ph.read1ByteTxRx(port, 2, 70) == (0, COMM_SUCCESS, 0)


def test_wire_timing_paces_answers_by_baud_and_return_delay() -> None:
    """Lower bounds only: a paced answer can never come earlier than the bus allows."""
    emu = Emulator([ServoSpec(dxl_id=1)], baud_rate_bps=9600, wire_timing=True, clock="manual")
    with emu:
        raw = RawPort(emu.port_path, 9600)
        ping = build_instruction(1, Inst.PING)
        t0 = time.monotonic()
        assert len(raw.xfer(ping, 14)) == 14
        elapsed = time.monotonic() - t0
        wire_s = (10 + 14) * 10 / 9600 + 250 * 2e-6
        assert elapsed >= wire_s * 0.95
        raw.close()
    # three answers of a sync read come one after another
    emu = Emulator([ServoSpec(dxl_id=i) for i in (1, 2, 3)], baud_rate_bps=9600, wire_timing=True, clock="manual")
    with emu:
        raw = RawPort(emu.port_path, 9600)
        req = build_instruction(0xFE, Inst.SYNC_READ, H("84 00 04 00 01 02 03"))
        t0 = time.monotonic()
        got = raw.xfer(req, 45)
        elapsed = time.monotonic() - t0
        assert len(got) == 45
        assert elapsed >= (len(req) + 45) * 10 / 9600 * 0.95
        raw.close()
    assert math.isclose(emu.servo(1).return_delay_s, 500e-6)


def test_return_delay_time_delays_each_answer() -> None:
    """At 1 Mbps the Return Delay Time (2 us per unit) dominates; lower bounds only."""
    emu = Emulator([ServoSpec(dxl_id=i) for i in (1, 2, 3)], baud_rate_bps=1_000_000, wire_timing=True, clock="manual")
    with emu:
        raw = RawPort(emu.port_path, 1_000_000)
        for i in (1, 2, 3):
            emu.write_register(i, "return_delay_time", 254)  # 508 us
        t0 = time.monotonic()
        got = raw.xfer(build_instruction(0xFE, Inst.PING), 3 * 14)
        elapsed = time.monotonic() - t0
        assert [got[k * 14 + 4] for k in range(3)] == [1, 2, 3]  # broadcast ping: ID order
        assert elapsed >= 3 * 508e-6
        for i in (1, 2, 3):
            emu.write_register(i, "return_delay_time", 0)
        assert len(raw.xfer(build_instruction(0xFE, Inst.PING), 3 * 14)) == 3 * 14
        raw.close()


def test_non_standard_baud_4_5_mbps_is_recognised() -> None:
    """pyserial sets 4.5 Mbps through BOTHER/termios2; the emulator reads it back the same way."""
    serial = pytest.importorskip("serial")
    with Emulator([ServoSpec(dxl_id=1)], baud_rate_bps=4_500_000, clock="manual") as emu:
        ser = serial.Serial(emu.port_path, baudrate=4_500_000, timeout=0.5)
        ser.write(build_instruction(1, Inst.PING))
        assert ser.read(14) == build_status(1, 0, bytes((0xFC, 0x03, emu.read_register(1, "firmware_version"))))
        ser.baudrate = 3_000_000
        ser.write(build_instruction(1, Inst.PING))
        assert ser.read(14) == b""
        ser.close()
