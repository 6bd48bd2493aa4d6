"""Fast Sync Read reply parsing over a real pty with the real SDK: stuffed and unstuffed replies.

A scripted responder on the pty's master answers one Fast Sync Read with bytes
built here (the emulator never byte-stuffs fast replies, and dynamixel-sdk does not
un-stuff them), so the driver's own parser is checked on both forms.
"""

from __future__ import annotations

import os
import threading
import tty

import pytest

from agents.dynamixel.config import ErrorBudget
from agents.dynamixel.port import open_port
from agents.dynamixel.transport import Transport
from agents.sim.protocol import crc16

HEADER = bytes((0xFF, 0xFF, 0xFD, 0x00))


def _fast_reply(slots: list[tuple[int, int, bytes]], stuffed: bool) -> bytes:
    """Fast status packet; with ``stuffed`` every FF FF FD in the body gets an extra FD."""
    raw = bytearray((0x55,))
    for error, dxl_id, data in slots:
        raw += bytes((error, dxl_id)) + data + b"\0\0"  # per-slot CRC (not checked by the SDK)
    body = bytes(raw[:-2])  # the last CRC is the packet's
    if stuffed:
        body = body.replace(b"\xff\xff\xfd", b"\xff\xff\xfd\xfd")
    n = len(body) + 2
    pkt = HEADER + bytes((0xFE, n & 0xFF, n >> 8)) + body
    crc = crc16(pkt)
    return pkt + bytes((crc & 0xFF, crc >> 8))


def _serve_once(master: int, reply: bytes) -> threading.Thread:
    def run() -> None:
        os.read(master, 1024)  # the instruction
        os.write(master, reply)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t


@pytest.mark.parametrize("stuffed", [True, False])
def test_fast_sync_read_decodes_replies_containing_the_header_pattern(stuffed):
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    data1 = bytes((0x10, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x01, 0x02, 0x03, 0x04))  # velocity -> FF FF FD..
    data2 = bytes(range(10))
    reply = _fast_reply([(0x80, 1, data1), (0, 2, data2)], stuffed)
    port = open_port(path, 57600)
    try:
        tx = Transport(port, path, ErrorBudget(retries_per_tick=0))
        t = _serve_once(master, reply)
        datas, errors = tx.sync_read([1, 2], 126, 10, fast=True)
        t.join(2)
        assert datas == [data1, data2]
        assert errors == [0x80, 0]  # ALERT bit of ID 1 kept
        assert tx.stats().corrupt == 0
    finally:
        port.closePort()
        os.close(master)
        os.close(slave)
