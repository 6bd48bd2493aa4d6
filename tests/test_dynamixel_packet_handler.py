"""agents/dynamixel/packet_handler.py gives the bytes dynamixel-sdk's own handler gives."""

import random

from dynamixel_sdk import PacketHandler

from agents.dynamixel.packet_handler import FastPacketHandler


def _packet(rng: random.Random) -> list[int]:
    n = rng.randint(3, 200)  # instruction and parameters
    # bytes biased toward FF and FD, so that FF FF FD (the stuffing pattern) turns up often
    body = [rng.choice((0xFF, 0xFD, 0x00, rng.randint(0, 255))) for _ in range(n)]
    length = n + 2
    return [0xFF, 0xFF, 0xFD, 0x00, rng.randint(0, 253), length & 0xFF, length >> 8, *body, 0, 0]


def test_crc_and_stuffing_match_the_sdk_on_random_packets():
    ref, fast = PacketHandler(2.0), FastPacketHandler()
    rng = random.Random(7)
    stuffed = 0
    for _ in range(5000):
        pkt = _packet(rng)
        a, b = [*pkt, 0, 0, 0, 0], [*pkt, 0, 0, 0, 0]
        assert ref.addStuffing(a) == fast.addStuffing(b)
        assert a == b  # the SDK's txPacket relies on the change in place
        stuffed += b"\xff\xff\xfd" in bytes(pkt[5:-2])
        for size in (len(pkt) - 2, 7, 1):
            assert ref.updateCRC(0, a, size) == fast.updateCRC(0, b, size)
        assert ref.updateCRC(0x1234, pkt, len(pkt)) == fast.updateCRC(0x1234, pkt, len(pkt))
    assert stuffed > 100, "the random packets must exercise the SDK's own stuffing path"


def test_a_real_sync_write_packet_is_unchanged():
    # Goal Position of 4 motors; no FF FF FD inside: the fast path returns the packet as it is
    pkt = [0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x1B, 0x00, 0x83, 0x74, 0x00, 0x04, 0x00]
    for dxl_id in range(1, 5):
        pkt += [dxl_id, 0x00, 0x08, 0x00, 0x00]
    pkt += [0, 0]
    before = list(pkt)
    assert FastPacketHandler().addStuffing(pkt) is pkt and pkt == before
