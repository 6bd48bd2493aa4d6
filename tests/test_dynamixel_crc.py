"""The compiled Protocol 2.0 CRC-16 (agents/dynamixel/_wire_core.c) against its Python reference."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.dynamixel import crc

_wire_core = pytest.importorskip("agents.dynamixel._wire_core", reason="the compiled CRC is not built")

# The e-Manual's Protocol 2.0 example: Ping to ID 1 is FF FF FD 00 01 03 00 01, CRC 19 4E (low byte first).
PING_ID1 = bytes.fromhex("fffffd0001030001")


def test_the_shipped_crc16_is_the_compiled_one() -> None:
    # The build is part of `make venv` and of the wheel: a silent fallback would cost the agent
    # about 100 us per tick on a 6-joint bus.
    assert crc.crc16 is _wire_core.crc16


def test_both_give_the_e_manual_example() -> None:
    assert _wire_core.crc16(PING_ID1) == crc.crc16_reference(PING_ID1) == 0x4E19


@settings(max_examples=400, deadline=None)
@given(data=st.binary(max_size=300), start=st.integers(0, 0xFFFF))
def test_bytes_like_inputs_give_the_reference_value(data: bytes, start: int) -> None:
    want = crc.crc16_reference(data, start)
    assert _wire_core.crc16(data, start) == want
    assert _wire_core.crc16(bytearray(data), start) == want
    assert _wire_core.crc16(memoryview(data), start) == want


@settings(max_examples=300, deadline=None)
@given(data=st.lists(st.integers(0, 255), max_size=300), start=st.integers(0, 0xFFFF))
def test_lists_of_ints_as_the_sdk_builds_them_give_the_reference_value(data: list[int], start: int) -> None:
    assert _wire_core.crc16(data, start) == crc.crc16_reference(data, start)
    assert _wire_core.crc16(tuple(data), start) == crc.crc16_reference(data, start)


def test_a_packet_checked_in_pieces_gives_the_whole_packets_crc() -> None:
    whole = _wire_core.crc16(PING_ID1)
    assert _wire_core.crc16(PING_ID1[5:], _wire_core.crc16(PING_ID1[:5])) == whole


@pytest.mark.parametrize("bad", [None, 3.5, ["a"], [1.5], object()])
def test_what_is_not_bytes_or_ints_is_a_type_error(bad) -> None:
    with pytest.raises(TypeError):
        _wire_core.crc16(bad)


def test_the_reference_is_picked_when_asked(monkeypatch) -> None:
    monkeypatch.setenv(crc.CORE_ENV, "python")
    assert crc._pick() is crc.crc16_reference
    monkeypatch.setenv(crc.CORE_ENV, "auto")
    assert crc._pick() is _wire_core.crc16
