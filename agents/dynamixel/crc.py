"""The Protocol 2.0 CRC-16 (polynomial 0x8005), one implementation for the bus and the emulator.

:func:`crc16` is the compiled one (agents/dynamixel/_wire_core.c, about 50 times faster on a
status packet) when it is built, else :func:`crc16_reference`, the Python loop below. The two give
the same value for every input (tests/test_dynamixel_crc.py). ``IGBT_WIRE_CORE=python`` picks the
reference, for a comparison.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger(__name__)
CORE_ENV = "IGBT_WIRE_CORE"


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


def crc16_reference(data, crc: int = 0) -> int:
    """CRC-16 of ``data`` (bytes, or a list of ints) continuing from ``crc`` (0 for a fresh packet)."""
    table = CRC_TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ b) & 0xFF]
    return crc


def _pick():
    if os.environ.get(CORE_ENV, "auto") == "python":
        return crc16_reference
    try:
        from agents.dynamixel._wire_core import crc16 as compiled
    except ImportError as exc:
        log.warning(
            "the compiled CRC (agents/dynamixel/_wire_core.c) does not import (%s): the Python loop runs "
            "instead, at about 20 us per status packet; reinstall with a C compiler present (make venv)",
            exc,
        )
        return crc16_reference
    return compiled


crc16 = _pick()
"""CRC-16 of ``data`` (bytes-like, or a sequence of ints) continuing from ``crc``: compiled if built."""
