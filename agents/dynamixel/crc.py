"""The Protocol 2.0 CRC-16 (polynomial 0x8005), one implementation for the bus and the emulator."""

from __future__ import annotations


def _make_crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


CRC_TABLE = _make_crc_table()
"""The ROBOTIS CRC-16 table (polynomial 0x8005), precomputed once."""


def crc16(data, crc: int = 0) -> int:
    """CRC-16 of ``data`` (bytes, or a list of ints) continuing from ``crc`` (0 for a fresh packet)."""
    table = CRC_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc
