"""Protocol 2.0 framing (agents/sim/protocol.py) against the e-Manual's example packets."""

from __future__ import annotations

import pytest
from dynamixel_sdk import PacketHandler

from agents.sim.protocol import (
    CRC_TABLE,
    Inst,
    PacketParser,
    build_fast_status,
    build_instruction,
    build_status,
    crc16,
    stuff,
    unstuff,
)

H = bytes.fromhex


# (instruction packet, status packet) pairs from the e-Manual's Protocol 2.0 page (XM430-W210, fw 38).
EXAMPLES = {
    "ping": (H("FF FF FD 00 01 03 00 01 19 4E"), H("FF FF FD 00 01 07 00 55 00 06 04 26 65 5D")),
    "read": (H("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"), H("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0")),
    "write": (H("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"), H("FF FF FD 00 01 04 00 55 00 A1 0C")),
    "reg_write": (H("FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E"), H("FF FF FD 00 01 04 00 55 00 A1 0C")),
    "action": (H("FF FF FD 00 01 03 00 05 02 CE"), H("FF FF FD 00 01 04 00 55 00 A1 0C")),
    "factory_reset": (H("FF FF FD 00 01 04 00 06 01 A1 E6"), H("FF FF FD 00 01 04 00 55 00 A1 0C")),
    "reboot": (H("FF FF FD 00 01 03 00 08 2F 4E"), H("FF FF FD 00 01 04 00 55 00 A1 0C")),
    "clear": (H("FF FF FD 00 01 08 00 10 01 44 58 4C 22 B1 DC"), H("FF FF FD 00 01 04 00 55 00 A1 0C")),
}


def test_crc_table_is_the_robotis_polynomial() -> None:
    assert len(CRC_TABLE) == 256
    assert CRC_TABLE[:4] == (0x0000, 0x8005, 0x800F, 0x000A)


@pytest.mark.parametrize("name", sorted(EXAMPLES))
def test_crc_of_emanual_examples(name: str) -> None:
    for pkt in EXAMPLES[name]:
        assert crc16(pkt[:-2]) == pkt[-2] | pkt[-1] << 8


def test_crc_matches_the_sdk() -> None:
    data = bytes(range(256)) * 2
    assert crc16(data) == PacketHandler(2.0).updateCRC(0, list(data), len(data))
    assert crc16(data[100:], crc16(data[:100])) == crc16(data)


def test_build_instructions_byte_for_byte() -> None:
    assert build_instruction(1, Inst.PING) == EXAMPLES["ping"][0]
    assert build_instruction(1, Inst.READ, H("84 00 04 00")) == EXAMPLES["read"][0]
    assert build_instruction(1, Inst.WRITE, H("74 00 00 02 00 00")) == EXAMPLES["write"][0]
    assert build_instruction(1, Inst.REG_WRITE, H("68 00 C8 00 00 00")) == EXAMPLES["reg_write"][0]
    assert build_instruction(1, Inst.ACTION) == EXAMPLES["action"][0]
    assert build_instruction(1, Inst.FACTORY_RESET, H("01")) == EXAMPLES["factory_reset"][0]
    assert build_instruction(1, Inst.REBOOT) == EXAMPLES["reboot"][0]
    assert build_instruction(1, Inst.CLEAR, H("01 44 58 4C 22")) == EXAMPLES["clear"][0]
    assert build_instruction(0xFE, Inst.PING) == H("FF FF FD 00 FE 03 00 01 31 42")
    assert build_instruction(0xFE, Inst.SYNC_READ, H("84 00 04 00 01 02")) == H(
        "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"
    )
    assert build_instruction(0xFE, Inst.SYNC_WRITE, H("74 00 04 00 01 96 00 00 00 02 AA 00 00 00")) == H(
        "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87"
    )
    assert build_instruction(0xFE, Inst.BULK_READ, H("01 90 00 02 00 02 92 00 01 00")) == H(
        "FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05"
    )
    assert build_instruction(0xFE, Inst.BULK_WRITE, H("01 20 00 02 00 A0 00 02 1F 00 01 00 50")) == H(
        "FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68"
    )


def test_build_status_byte_for_byte() -> None:
    assert build_status(1, 0, H("06 04 26")) == EXAMPLES["ping"][1]
    assert build_status(2, 0, H("06 04 26")) == H("FF FF FD 00 02 07 00 55 00 06 04 26 6F 6D")
    assert build_status(1, 0, H("A6 00 00 00")) == EXAMPLES["read"][1]
    assert build_status(2, 0, H("1F 08 00 00")) == H("FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE")
    assert build_status(1, 0) == EXAMPLES["write"][1]
    assert build_status(1, 0, H("77 00")) == H("FF FF FD 00 01 06 00 55 00 77 00 C3 69")
    assert build_status(2, 0, H("24")) == H("FF FF FD 00 02 05 00 55 00 24 8B A9")


def test_stuffing_round_trip_and_length() -> None:
    body = bytes((Inst.STATUS, 0)) + H("FF FF FD 00 FF FF FD")
    assert stuff(body) == bytes((Inst.STATUS, 0)) + H("FF FF FD FD 00 FF FF FD FD")
    assert unstuff(stuff(body)) == body
    pkt = build_status(1, 0, H("FF FF FD 00"))
    assert pkt[5] | pkt[6] << 8 == len(pkt) - 7 == 1 + 1 + 5 + 2
    assert H("FF FF FD FD") in pkt[7:]
    # the SDK removes our stuffing the same way
    sdk = PacketHandler(2.0).removeStuffing(list(pkt))
    assert bytes(sdk[8 : 8 + 5]) == H("00 FF FF FD 00")


def test_parser_handles_garbage_split_packets_and_bad_crc() -> None:
    parser = PacketParser()
    read = EXAMPLES["read"][0]
    assert parser.feed(b"\x00\x13garbage" + read[:5]) == []
    (pkt,) = parser.feed(read[5:] + EXAMPLES["ping"][0][:2])
    assert (pkt.dxl_id, pkt.inst, pkt.params, pkt.crc_ok) == (1, Inst.READ, H("84 00 04 00"), True)
    (ping,) = parser.feed(EXAMPLES["ping"][0][2:])
    assert ping.inst == Inst.PING and ping.params == b""
    bad = bytearray(EXAMPLES["write"][0])
    bad[-1] ^= 0x55
    (w,) = parser.feed(bytes(bad))
    assert not w.crc_ok and w.dxl_id == 1
    stuffed = build_instruction(1, Inst.WRITE, H("64 00 FF FF FD 00"))
    (s,) = parser.feed(stuffed)
    assert s.crc_ok and s.params == H("64 00 FF FF FD 00")
    assert parser.dropped_bytes >= 9


def test_fast_status_layout_running_crcs() -> None:
    pkt = build_fast_status([(0, 1, H("10 20")), (0x80, 2, H("30 40"))])
    assert pkt[:8] == H("FF FF FD 00 FE") + bytes((1 + 2 * 6, 0, Inst.STATUS))
    assert pkt[8:12] == H("00 01 10 20")
    assert pkt[12] | pkt[13] << 8 == crc16(pkt[:12])
    assert pkt[14:18] == H("80 02 30 40")
    assert pkt[-2] | pkt[-1] << 8 == crc16(pkt[:-2])


def test_parser_recovers_from_a_truncated_packet_without_timing() -> None:
    parser = PacketParser()
    read = EXAMPLES["read"][0]
    ping = EXAMPLES["ping"][0]
    assert parser.feed(read[:9]) == []  # cut short: the rest never comes
    (pkt,) = parser.feed(ping)
    assert pkt.inst == Inst.PING and pkt.crc_ok
    assert parser.dropped_bytes == 9
    # a packet split at any point still parses
    for cut in range(1, len(read)):
        assert parser.feed(read[:cut]) == []
        (again,) = parser.feed(read[cut:])
        assert again.raw == read
