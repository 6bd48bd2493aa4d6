"""agents/dynamixel/frames.py builds the bytes dynamixel-sdk builds, and takes the replies it takes.

The SDK is the reference, driven through a port that records what it writes and serves a chosen
byte stream in chosen chunks; our frames are compared with it on random parameters biased toward
the stuffing pattern (FF FF FD), and on random reply streams with garbage, false headers, bad
lengths, bad CRCs and stuffed data.
"""

from __future__ import annotations

import random

from dynamixel_sdk import COMM_RX_CORRUPT, COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.dynamixel import frames
from agents.dynamixel.crc import crc16_reference

_biased_byte = st.sampled_from([0xFF, 0xFD, 0x00, 0x55, 0xFE]) | st.integers(0, 255)


class _Port:
    """Just enough of a PortHandler for the SDK's packet functions: records writes, serves a stream."""

    def __init__(self, stream: bytes = b"", chunks: list[int] | None = None) -> None:
        self.written = b""
        self.stream, self.chunks = stream, list(chunks or [])
        self.is_using = False

    def clearPort(self) -> None:
        pass

    def writePort(self, packet) -> int:
        self.written += bytes(packet)
        return len(packet)

    def setPacketTimeout(self, _n) -> None:
        pass

    def readPort(self, length: int) -> bytes:
        n = min(length, self.chunks.pop(0) if self.chunks else length)
        out, self.stream = self.stream[:n], self.stream[n:]
        return out

    def isPacketTimeout(self) -> bool:
        return not self.stream


@settings(max_examples=300, deadline=None)
@given(
    address=st.integers(0, 0xFFFF),
    length=st.integers(1, 40),
    motors=st.integers(1, 12),
    data=st.data(),
)
def test_sync_write_is_the_sdks_bytes(address: int, length: int, motors: int, data) -> None:
    param = bytes(data.draw(st.lists(_biased_byte, min_size=motors * (1 + length), max_size=motors * (1 + length))))
    port = _Port()
    assert PacketHandler(2.0).syncWriteTxOnly(port, address, length, list(param), len(param)) == COMM_SUCCESS
    _assert_same_as_sdk(frames.sync_write_packet(address, length, param), port.written)


def _assert_same_as_sdk(ours: bytes, sdk: bytes) -> None:
    if frames.STUFF_PATTERN not in sdk[7:-2]:
        assert ours == sdk
        return
    # The SDK sends this one unstuffed (its txPacket drops what addStuffing returns); ours is
    # stuffed as the e-Manual says, and is the SDK's packet once the stuffing is taken out.
    assert len(ours) > len(sdk)
    assert frames.unstuff_packet(ours)[:-2] == sdk[:-2]
    assert frames.StatusScan.crc_ok(ours)


def test_a_stuffed_sync_write_is_what_the_emulator_applies() -> None:
    from agents.sim.protocol import PacketParser  # the emulator's own parser

    # Goal Current -1 (FF FF) then a Goal Velocity whose low byte is FD: the stuffing pattern.
    param = bytes([1, 0xFF, 0xFF, 0xFD, 0, 0, 0])
    pkt = frames.sync_write_packet(102, 6, param)
    assert frames.STUFFED in pkt
    got = PacketParser().feed(pkt)
    assert len(got) == 1 and got[0].crc_ok and got[0].inst == frames.INST_SYNC_WRITE
    assert got[0].params == bytes([102, 0, 6, 0]) + param


@settings(max_examples=300, deadline=None)
@given(
    address=st.integers(0, 0xFFFF), length=st.integers(1, 0xFFFF), ids=st.lists(_biased_byte, min_size=1, max_size=20)
)
def test_fast_sync_read_request_is_the_sdks_bytes(address: int, length: int, ids: list[int]) -> None:
    port = _Port()
    assert PacketHandler(2.0).syncReadTx(port, address, length, ids, len(ids), True) == COMM_SUCCESS
    _assert_same_as_sdk(frames.fast_sync_read_packet(address, length, ids), port.written)


def _status(rng: random.Random, dxl_id: int = 0xFE) -> bytes:
    """A status packet with random, byte-stuffed parameters (as a motor or the emulator sends it)."""
    params = bytes(rng.choice((0xFF, 0xFD, rng.randint(0, 255))) for _ in range(rng.randint(1, 60)))
    return frames.instruction_packet(dxl_id, frames.INST_STATUS, params)


def _noise(rng: random.Random) -> bytes:
    pieces = [
        bytes(rng.randint(0, 255) for _ in range(rng.randint(0, 6))),
        b"\xff\xff\xfd\xfd",  # stuffed data, not a header
        b"\xff\xff\xfd\x00\xff\x05\x00\x55",  # a header with an ID too high
        b"\xff\xff\xfd\x00\x01\xff\x7f\x55",  # a header with a Length past 1024
        b"\xff\xff\xfd\x00\x01\x04\x00\x03",  # not a status instruction
        b"\xff\xff",
    ]
    return b"".join(rng.choice(pieces) for _ in range(rng.randint(0, 3)))


def _scan(stream: bytes, chunks: list[int], max_id: int) -> tuple[int, bytes]:
    """What our receive loop does with the stream (agents/dynamixel/transport.py, Transport._receive)."""
    port, scan, received = _Port(stream, chunks), frames.StatusScan(max_id), False
    while True:
        data = port.readPort(scan.missing)
        if data:
            received = True
            packet = scan.feed(data)
            if packet is not None:
                return (COMM_SUCCESS if scan.crc_ok(packet) else COMM_RX_CORRUPT), packet
        if port.isPacketTimeout():
            return (COMM_RX_CORRUPT if received else COMM_RX_TIMEOUT), b""


def test_replies_are_taken_or_refused_as_the_sdk_does() -> None:
    rng = random.Random(11)
    seen = {COMM_SUCCESS: 0, COMM_RX_CORRUPT: 0, COMM_RX_TIMEOUT: 0}
    for _ in range(3000):
        packet = _status(rng)
        if rng.random() < 0.15:  # a corrupted byte after the header
            k = rng.randrange(8, len(packet))
            packet = packet[:k] + bytes((packet[k] ^ 0x5A,)) + packet[k + 1 :]
        if rng.random() < 0.1:  # truncated
            packet = packet[: rng.randrange(0, len(packet))]
        stream = _noise(rng) + packet + _noise(rng)
        if rng.random() < 0.03:  # a silent bus
            stream = b""
        chunks = [rng.randint(1, 30) for _ in range(40)]
        ref_port = _Port(stream, chunks)
        ref_packet, ref_result = PacketHandler(2.0).rxPacket(ref_port, True)
        result, ours = _scan(stream, chunks, 0xFE)
        assert result == ref_result, (stream.hex(), ref_result, result)
        if result == COMM_SUCCESS:
            total = (ref_packet[5] | ref_packet[6] << 8) + 7
            assert ours == bytes(ref_packet[:total])
        seen[result] += 1
    assert min(seen.values()) > 20, f"the random streams must exercise every outcome: {seen}"


@settings(max_examples=300, deadline=None)
@given(params=st.lists(_biased_byte, min_size=1, max_size=80))
def test_unstuffing_gives_the_sdks_packet(params: list[int]) -> None:
    packet = frames.instruction_packet(0xFE, frames.INST_STATUS, bytes(params))
    ref = PacketHandler(2.0).removeStuffing(list(packet))
    total = (ref[5] | ref[6] << 8) + 7
    ours = frames.unstuff_packet(packet)
    assert ours[:-2] == bytes(ref[: total - 2])
    assert ours[7:-2] == bytes((frames.INST_STATUS, *params))


def test_a_real_packet_checks_with_the_reference_crc() -> None:
    # Goal Position of motors 1 and 2 (e-Manual's Sync Write example shape): its CRC is the reference's.
    pkt = frames.sync_write_packet(116, 4, bytes([1, 0x96, 0, 0, 0, 2, 0xAA, 0, 0, 0]))
    assert pkt[:8] == bytes.fromhex("fffffd00fe110083")
    assert crc16_reference(pkt[:-2]) == pkt[-2] | pkt[-1] << 8
