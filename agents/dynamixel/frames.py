"""Protocol 2.0 frames for the two transactions of every tick, built and parsed as bytes.

dynamixel-sdk builds each packet as a Python list of ints and walks it byte by byte (stuffing,
CRC, header search); on a 6-joint bus with three Sync Writes and one Fast Sync Read per tick that
was about a third of the agent's CPU. Here the same frames are built with bytes operations and the
compiled CRC (agents/dynamixel/crc.py), so the tick's Sync Writes can also leave in one ``write``.
Everything else (pings, single reads and writes, plain Sync Read, reboot) stays the SDK's.

The frames are byte for byte the SDK's (tests/test_dynamixel_frames.py) but for one case: a packet
whose parameters hold FF FF FD is byte-stuffed here, as the e-Manual requires, where the SDK's
``txPacket`` drops the result of its own ``addStuffing`` and sends it unstuffed. The framing
primitives (stuffing, CRC, packet building) are the emulator's too (agents/sim/protocol.py). A reply is accepted
or refused by the SDK's rules: a header FF FF FD not followed by FD, reserved byte 0, an ID no
higher than expected, a length of at most 1024, instruction 0x55 (status) and a CRC that matches;
bytes before a header are dropped, a header that fails the checks is skipped one byte at a time.
"""

from __future__ import annotations

from collections.abc import Sequence

from agents.dynamixel.crc import crc16

HEADER = b"\xff\xff\xfd\x00"
STUFF_PATTERN = b"\xff\xff\xfd"
STUFFED = b"\xff\xff\xfd\xfd"
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_STATUS = 0x55
BROADCAST_ID = 0xFE
RX_MAX_LENGTH = 1024
"""The largest Length field the SDK accepts in a reply (its RXPACKET_MAX_LEN)."""
STATUS_MIN_BYTES = 11
"""Header (4), ID, Length (2), Instruction, Error, CRC (2): the shortest status packet."""


def stuff(body: bytes) -> bytes:
    """Insert 0xFD after each FF FF FD in the instruction+parameter bytes."""
    if STUFF_PATTERN in body:
        return body.replace(STUFF_PATTERN, STUFFED)
    return body


def unstuff(body: bytes) -> bytes:
    """Remove the stuffing byte of each FF FF FD FD."""
    if STUFFED in body:
        return body.replace(STUFFED, STUFF_PATTERN)
    return body


def build_packet(dxl_id: int, body: bytes) -> bytes:
    """Frame ``body`` (instruction byte + unstuffed parameters) for ``dxl_id``: stuffed, with its CRC."""
    body = stuff(body)
    n = len(body) + 2
    head = HEADER + bytes((dxl_id, n & 0xFF, n >> 8))
    crc = crc16(body, crc16(head))
    return head + body + bytes((crc & 0xFF, crc >> 8))


def instruction_packet(dxl_id: int, instruction: int, params: bytes) -> bytes:
    """One instruction packet: header, ID, Length, instruction and ``params`` byte-stuffed, CRC."""
    return build_packet(dxl_id, bytes((instruction,)) + params)


def sync_write_packet(address: int, length: int, param: bytes) -> bytes:
    """Sync Write of ``length`` bytes at ``address``; ``param`` is ``[ID, data...]`` per motor."""
    head = bytes((address & 0xFF, address >> 8, length & 0xFF, length >> 8))
    return instruction_packet(BROADCAST_ID, INST_SYNC_WRITE, head + param)


def fast_sync_read_packet(address: int, length: int, ids: Sequence[int]) -> bytes:
    """Fast Sync Read of ``length`` bytes at ``address`` from ``ids`` (one reply for all)."""
    head = bytes((address & 0xFF, address >> 8, length & 0xFF, length >> 8))
    return instruction_packet(BROADCAST_ID, INST_FAST_SYNC_READ, head + bytes(ids))


def fast_sync_read_timeout_bytes(length: int, n_ids: int) -> int:
    """The byte count the SDK sizes a Fast Sync Read's answer window on."""
    return (STATUS_MIN_BYTES + length) * n_ids


class StatusScan:
    """Finds one status packet in bytes as they arrive, by the SDK's rules (module docstring).

    :meth:`feed` returns ``None`` while more bytes are needed, else the whole packet, whose CRC
    :meth:`crc_ok` checks. ``max_id`` is the highest ID accepted (0xFE for a Fast Sync Read's
    broadcast reply, 0xFC otherwise).
    """

    def __init__(self, max_id: int) -> None:
        self.max_id = max_id
        self.buf = bytearray()
        self.wanted = STATUS_MIN_BYTES

    @property
    def missing(self) -> int:
        """How many more bytes the packet needs, at least one."""
        return max(1, self.wanted - len(self.buf))

    def feed(self, data: bytes) -> bytes | None:
        buf = self.buf
        buf += data
        while len(buf) >= self.wanted:
            at = self._header_at()
            if at < 0:
                del buf[: len(buf) - 3]  # keep what could be the start of a header
                self.wanted = STATUS_MIN_BYTES
                return None
            if at:
                del buf[:at]
                self.wanted = STATUS_MIN_BYTES
                continue
            length = buf[5] | buf[6] << 8
            if buf[4] > self.max_id or length > RX_MAX_LENGTH or buf[7] != INST_STATUS:
                del buf[0]
                self.wanted = STATUS_MIN_BYTES
                continue
            self.wanted = length + 7
            if len(buf) >= self.wanted:
                return bytes(buf[: self.wanted])
        return None

    def _header_at(self) -> int:
        """Index of the first FF FF FD 00 not stuffed (FF FF FD FD is data), or -1."""
        buf, start = self.buf, 0
        while True:
            at = buf.find(STUFF_PATTERN, start)
            if at < 0 or at + 3 >= len(buf):
                return -1
            if buf[at + 3] == 0x00:
                return at
            start = at + 1

    @staticmethod
    def crc_ok(packet: bytes) -> bool:
        return crc16(memoryview(packet)[:-2]) == (packet[-2] | packet[-1] << 8)


def unstuff_packet(packet: bytes) -> bytes:
    """The packet without byte stuffing (FF FF FD FD -> FF FF FD after the header), Length fixed."""
    body = packet[7:-2]
    if STUFFED not in body:
        return packet
    body = unstuff(body)
    length = len(body) + 2
    return packet[:5] + bytes((length & 0xFF, length >> 8)) + body + packet[-2:]
