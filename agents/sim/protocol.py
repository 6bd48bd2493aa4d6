"""Dynamixel Protocol 2.0 framing: CRC-16, byte stuffing, packet building and parsing.

A packet is ``FF FF FD 00 | ID | LEN_L LEN_H | INST | params... | CRC_L CRC_H`` where
LEN counts the instruction, the (stuffed) parameters and the CRC, and the CRC-16
(polynomial 0x8005, no reflection, initial value 0) covers everything from the first
header byte to the last parameter, *after* byte stuffing. Stuffing inserts an extra
0xFD after every ``FF FF FD`` that occurs from the instruction byte on, so the
header pattern can never appear inside a packet; the receiver checks the CRC on the
stuffed bytes and removes the stuffing afterwards. Status packets use instruction
0x55 and carry an error byte before their parameters.

Pure functions plus a small incremental parser; no I/O here.
"""

from __future__ import annotations

from dataclasses import dataclass

from agents.dynamixel.crc import CRC_TABLE, crc16  # noqa: F401 (CRC_TABLE: part of this module's API)
from agents.dynamixel.frames import (  # noqa: F401 (one framing for the bus and the emulator; part of this API)
    BROADCAST_ID,
    HEADER,
    STUFF_PATTERN,
    STUFFED,
    build_packet,
    stuff,
    unstuff,
)


class Inst:
    """Instruction codes (Protocol 2.0)."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


def build_instruction(dxl_id: int, inst: int, params: bytes = b"") -> bytes:
    """An instruction packet (used by tests and tools; the SDK builds its own)."""
    return build_packet(dxl_id, bytes((inst,)) + params)


def build_status(dxl_id: int, error: int, params: bytes = b"") -> bytes:
    """A status packet from ``dxl_id`` with ``error`` and ``params``."""
    return build_packet(dxl_id, bytes((Inst.STATUS, error)) + params)


def build_fast_status(slots: list[tuple[int, int, bytes]]) -> bytes:
    """The one combined status packet of Fast Sync/Bulk Read.

    ``slots`` are ``(error, dxl_id, data)`` in answer order. On the wire the packet
    has ID 0xFE and carries ``[ERR ID DATA CRC_L CRC_H]`` per servo; each servo's
    CRC is the running CRC of the packet up to its data, so the last one is the
    packet's own CRC.
    """
    n_len = 1 + sum(len(d) + 4 for _, _, d in slots)
    out = bytearray(HEADER + bytes((BROADCAST_ID, n_len & 0xFF, n_len >> 8, Inst.STATUS)))
    crc = crc16(out)
    for error, dxl_id, data in slots:
        part = bytes((error, dxl_id)) + data
        out += part
        crc = crc16(part, crc)
        out += bytes((crc & 0xFF, crc >> 8))
        crc = crc16(out[-2:], crc)
    # Stuffing of a fast packet would shift the slots the SDK parses by position;
    # real servos face the same limit, and the patterns are rare in present values.
    return bytes(out)


@dataclass(slots=True)
class Packet:
    """One received instruction packet."""

    dxl_id: int
    inst: int
    params: bytes
    """Parameters after unstuffing."""
    crc_ok: bool
    raw: bytes


class PacketParser:
    """Incremental parser over a byte stream; yields complete packets.

    Bytes before a header are dropped. A packet whose CRC is wrong is still
    returned (``crc_ok=False``) so the addressed servo can answer with a CRC error.
    A packet cut short is recognised without any timing: the next packet's header
    shows up inside its body, where byte stuffing never lets one appear.
    """

    def __init__(self, max_length: int = 1024) -> None:
        self._buf = bytearray()
        self.max_length = max_length
        self.dropped_bytes = 0

    @property
    def pending(self) -> int:
        return len(self._buf)

    def clear(self) -> None:
        self.dropped_bytes += len(self._buf)
        self._buf.clear()

    def _complete_and_valid(self, total: int) -> bool:
        """A body ending FF FF with CRC FD 00 looks like a header; a valid CRC settles it."""
        buf = self._buf
        return len(buf) >= total and crc16(buf[: total - 2]) == (buf[total - 2] | buf[total - 1] << 8)

    def feed(self, data: bytes) -> list[Packet]:
        buf = self._buf
        buf += data
        out: list[Packet] = []
        while True:
            start = buf.find(HEADER)
            if start < 0:
                # keep a possible partial header at the end
                keep = 3 if len(buf) >= 3 else len(buf)
                self.dropped_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                return out
            if start:
                self.dropped_bytes += start
                del buf[:start]
            if len(buf) < 7:
                return out
            length = buf[5] | (buf[6] << 8)
            if length < 3 or length > self.max_length:
                self.dropped_bytes += 1
                del buf[:1]
                continue
            total = 7 + length
            # A header inside the body means this packet was cut short and a new one began:
            # stuffing keeps FF FF FD 00 out of every well-formed body (the CRC is excluded).
            # The header may also start in the claimed CRC (a lying length that ends one or two
            # bytes into the next packet): then only a valid CRC keeps the packet whole.
            cut = buf.find(HEADER, 4, min(len(buf), total + 3))
            if 0 < cut < total and not (cut >= total - 4 and self._complete_and_valid(total)):
                self.dropped_bytes += cut
                del buf[:cut]
                continue
            if len(buf) < total:
                return out
            raw = bytes(buf[:total])
            del buf[:total]
            crc = raw[-2] | (raw[-1] << 8)
            ok = crc16(raw[:-2]) == crc
            out.append(Packet(dxl_id=raw[4], inst=raw[7], params=unstuff(raw[8:-2]), crc_ok=ok, raw=raw))
