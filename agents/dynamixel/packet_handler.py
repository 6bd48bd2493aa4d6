"""dynamixel-sdk's Protocol 2.0 packet handler with its two per-byte loops made cheap.

Every packet the SDK sends goes through ``addStuffing`` (a Python loop over the packet that
allocates a 4 KiB list each time) and ``updateCRC`` (a Python loop that builds its 256-entry
table on every call); every answer through ``updateCRC`` again. On a 6-joint bus that was about
a quarter of the agent's CPU per tick (docs/performance.md, "Agent hot path"). This subclass
gives the same bytes:

- ``updateCRC``: the same CRC-16 (polynomial 0x8005) with its table built once.
- ``addStuffing``: a packet without the byte sequence FF FF FD after its header (nearly every
  packet) needs no stuffing and is left as it is, which is what the SDK's loop produces for it;
  any other packet goes through the SDK's own method unchanged.

Everything else is the SDK's.
"""

from __future__ import annotations

from dynamixel_sdk.protocol2_packet_handler import PKT_INSTRUCTION, PKT_LENGTH_H, PKT_LENGTH_L, Protocol2PacketHandler

from agents.dynamixel.crc import crc16

_STUFF_PATTERN = b"\xff\xff\xfd"


class FastPacketHandler(Protocol2PacketHandler):
    """``PacketHandler(2.0)`` with a cheap CRC and stuffing check (same bytes on the wire)."""

    def updateCRC(self, crc_accum: int, data_blk_ptr, data_blk_size: int) -> int:
        return crc16(data_blk_ptr[:data_blk_size], crc_accum)

    def addStuffing(self, packet):
        length = packet[PKT_LENGTH_L] | packet[PKT_LENGTH_H] << 8
        # The SDK looks for FF FF FD ending at the instruction byte or later, up to the CRC.
        if _STUFF_PATTERN not in bytes(packet[PKT_INSTRUCTION - 2 : PKT_INSTRUCTION + length - 2]):
            return packet
        return super().addStuffing(packet)
