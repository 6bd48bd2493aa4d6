"""Fuzzing the emulator's Protocol 2.0 side: framing (agents/sim/protocol.py) and the
instruction handling behind it (agents/sim/instructions.py, agents/sim/servo.py).

Hypothesis feeds random byte streams and mutated valid packets (bit flips, truncations,
wrong and huge length fields, bad CRCs, concatenations, interleaved garbage, every
instruction with random parameters, broadcast IDs) through :meth:`Emulator.serve_bytes`
(the same parser and per-packet path the pty thread runs, in-process). Asserted: nothing
raises, the parser never holds more than one maximal packet, a valid packet after
garbage is still parsed, and every servo's control table stays consistent (size,
read-only identity registers, every register within its static range, a valid mode and
baud rate). One test does the same over the real pty with dynamixel-sdk.

``IGBT_FUZZ_EXAMPLES`` raises the example count (docs/reliability.md, ``## Fuzzing``).
"""

from __future__ import annotations

import os
import struct
from datetime import timedelta

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sim_port import SimPort

from agents.dynamixel.table import BAUD_RATES
from agents.sim.emulator import Emulator, ServoSpec
from agents.sim.protocol import BROADCAST_ID, HEADER, Inst, PacketParser, build_instruction, crc16

EXAMPLES = int(os.environ.get("IGBT_FUZZ_EXAMPLES", "400"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=timedelta(seconds=2),
    derandomize=EXAMPLES <= 1000,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
IDS = (1, 2)
_FMT = {(1, False): "<B", (1, True): "<b", (2, False): "<H", (2, True): "<h", (4, False): "<I", (4, True): "<i"}


def make_emulator() -> Emulator:
    return Emulator([ServoSpec(dxl_id=1, model="XM430-W350"), ServoSpec(dxl_id=2, model="XL430-W250")], clock="manual")


def identity(emu: Emulator) -> list[tuple[int, int, int, int]]:
    return [
        (len(s.mem), s.get("model_number"), s.get("model_information"), s.get("firmware_version")) for s in emu.servos
    ]


def check_consistent(emu: Emulator, before: list[tuple[int, int, int, int]]) -> None:
    """Every servo's table: same size and identity, every register within its static range."""
    assert identity(emu) == before
    for s in emu.servos:
        for r in s.model.registers.values():
            if r.name.startswith("indirect_data_") or r.access == "R" or r.name == "bus_watchdog":
                continue  # data bytes alias other registers; read-only ones move with the physics
            value = struct.unpack_from(_FMT[(r.size, r.signed)], s.mem, r.address)[0]
            if r.minimum is not None:
                assert value >= r.minimum, (s.model.name, r.name, value)
            if r.maximum is not None:
                assert value <= r.maximum, (s.model.name, r.name, value)
        assert s.get("operating_mode") in (0, 1, 3, 4, 5, 16) or not s.model.measures_current
        assert s.mem[8] in BAUD_RATES


def status_packets(data: bytes) -> list[tuple[int, bool]]:
    """(ID, CRC ok) of each status packet in ``data`` (the emulator's answers)."""
    return [(p.dxl_id, p.crc_ok) for p in PacketParser().feed(data) if p.inst == Inst.STATUS]


# ---- strategies ----------------------------------------------------------------------------------
ids = st.sampled_from((*IDS, BROADCAST_ID, 0, 3, 200, 253, 255))
addresses = st.one_of(
    st.sampled_from(
        (7, 8, 10, 11, 31, 36, 38, 44, 48, 52, 64, 65, 68, 98, 100, 102, 104, 112, 116, 126, 132, 168, 224, 578, 634)
    ),
    st.integers(0, 700),
)
u16 = st.integers(0, 0xFFFF).map(lambda v: struct.pack("<H", v))
lengths = st.one_of(st.sampled_from((0, 1, 2, 4, 8, 28, 147)), st.integers(0, 0xFFFF)).map(
    lambda v: struct.pack("<H", v)
)
values = st.one_of(
    st.integers(-(2**31), 2**31 - 1).map(lambda v: struct.pack("<i", v)),
    st.integers(0, 0xFF).map(lambda v: bytes((v,))),
    u16,
    st.binary(max_size=12),
)


@st.composite
def params_for(draw, inst: int) -> bytes:
    a = draw(addresses).to_bytes(2, "little")
    if inst in (Inst.READ,):
        return a + draw(lengths)
    if inst in (Inst.WRITE, Inst.REG_WRITE):
        return a + draw(values)
    if inst in (Inst.SYNC_READ, Inst.FAST_SYNC_READ):
        return a + draw(lengths) + bytes(draw(st.lists(ids, max_size=6)))
    if inst == Inst.SYNC_WRITE:
        n = draw(st.integers(0, 6))
        return (
            a
            + struct.pack("<H", n)
            + b"".join(
                bytes((draw(ids),)) + draw(st.binary(min_size=n, max_size=n)) for _ in range(draw(st.integers(0, 3)))
            )
        )
    if inst in (Inst.BULK_READ, Inst.FAST_BULK_READ):
        return b"".join(
            bytes((draw(ids),)) + draw(addresses).to_bytes(2, "little") + draw(lengths)
            for _ in range(draw(st.integers(0, 4)))
        )
    if inst == Inst.BULK_WRITE:
        out = b""
        for _ in range(draw(st.integers(0, 3))):
            data = draw(values)
            out += bytes((draw(ids),)) + draw(addresses).to_bytes(2, "little") + struct.pack("<H", len(data)) + data
        return out
    if inst == Inst.FACTORY_RESET:
        return bytes(draw(st.lists(st.sampled_from((0x01, 0x02, 0xFF, 0x00, 0x7F)), max_size=2)))
    if inst == Inst.CLEAR:
        return draw(st.sampled_from((bytes((0x01, 0x44, 0x58, 0x4C, 0x22)), b"", b"\x01\x44")))
    return draw(st.binary(max_size=16))


INSTRUCTIONS = (
    Inst.PING,
    Inst.READ,
    Inst.WRITE,
    Inst.REG_WRITE,
    Inst.ACTION,
    Inst.FACTORY_RESET,
    Inst.REBOOT,
    Inst.CLEAR,
    Inst.SYNC_READ,
    Inst.SYNC_WRITE,
    Inst.FAST_SYNC_READ,
    Inst.BULK_READ,
    Inst.BULK_WRITE,
    Inst.FAST_BULK_READ,
    Inst.STATUS,
    0x00,
    0x07,
    0x99,
    0xFF,
)


@st.composite
def valid_packets(draw) -> bytes:
    inst = draw(st.sampled_from(INSTRUCTIONS))
    return build_instruction(draw(ids), inst, draw(params_for(inst)))


@st.composite
def mutated(draw, pkt: bytes) -> bytes:
    kind = draw(st.sampled_from(("none", "flip", "truncate", "length", "huge_length", "crc", "garbage")))
    b = bytearray(pkt)
    if kind == "flip":
        for _ in range(draw(st.integers(1, 4))):
            i = draw(st.integers(0, len(b) - 1))
            b[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "truncate":
        del b[draw(st.integers(0, len(b) - 1)) :]
    elif kind in ("length", "huge_length"):
        n = 0xFFFF if kind == "huge_length" and draw(st.booleans()) else draw(st.integers(0, 0xFFFF))
        b[5:7] = struct.pack("<H", n)
        if draw(st.booleans()):  # and a CRC that matches the lie
            crc = crc16(b[:-2])
            b[-2:] = struct.pack("<H", crc)
    elif kind == "crc":
        b[-1] ^= draw(st.integers(1, 255))
    elif kind == "garbage":
        i = draw(st.integers(0, len(b)))
        b[i:i] = draw(st.binary(min_size=1, max_size=8))
    return bytes(b)


@st.composite
def streams(draw) -> list[bytes]:
    """Chunks to feed: mutated packets, garbage and fake headers, in random cuts."""
    parts = []
    for _ in range(draw(st.integers(1, 8))):
        parts.append(
            draw(
                st.one_of(
                    valid_packets().flatmap(mutated),
                    st.binary(max_size=64),
                    st.just(HEADER + draw(st.binary(max_size=6))),
                )
            )
        )
    stream = b"".join(parts)
    cuts = sorted(draw(st.lists(st.integers(0, len(stream)), max_size=5)))
    return [stream[i:j] for i, j in zip([0, *cuts], [*cuts, len(stream)])]


def serve_all(emu: Emulator, chunks: list[bytes]) -> bytes:
    out = b""
    bound = 7 + PacketParser().max_length
    for chunk in chunks:
        out += emu.serve_bytes(chunk)
        assert emu.parser_pending_bytes <= bound
    return out


# ---- tests ---------------------------------------------------------------------------------------
@FUZZ
@given(st.lists(st.binary(max_size=512), max_size=8))
def test_random_bytes_never_raise_and_stay_bounded(chunks: list[bytes]) -> None:
    emu = make_emulator()
    before = identity(emu)
    serve_all(emu, chunks)
    check_consistent(emu, before)


@pytest.mark.slow
@FUZZ
@given(streams())
def test_mutated_packets_keep_the_servos_consistent(chunks: list[bytes]) -> None:
    emu = make_emulator()
    before = identity(emu)
    out = serve_all(emu, chunks)
    check_consistent(emu, before)
    assert all(crc_ok for _, crc_ok in status_packets(out))  # whatever it answers is well framed


@pytest.mark.slow
@FUZZ
@given(st.lists(valid_packets(), min_size=1, max_size=10))
def test_every_instruction_with_random_parameters(packets: list[bytes]) -> None:
    emu = make_emulator()
    before = identity(emu)
    serve_all(emu, [b"".join(packets)])
    check_consistent(emu, before)


@FUZZ
@given(st.binary(max_size=300), st.one_of(st.integers(0, 0xFFFF), st.integers(-4, 8)), st.binary(max_size=40))
def test_resynchronises_after_garbage_and_lying_headers(garbage: bytes, claimed: int, body: bytes) -> None:
    """A fake header (any claimed length, 65535 included, or one that ends a few bytes into the
    next packet) in the garbage never swallows the valid packet after it, and never makes the
    parser buffer more than one maximal packet."""
    parser = PacketParser()
    if claimed < 16:  # relative: the claimed packet ends ``claimed`` bytes past the body
        claimed = max(0, len(body) + claimed)
    fake = HEADER + bytes((1,)) + struct.pack("<H", claimed) + body
    valid = build_instruction(1, Inst.READ, bytes((132, 0, 4, 0)))
    got = parser.feed(garbage + fake)
    assert parser.pending <= 7 + parser.max_length
    got += parser.feed(valid)
    assert parser.pending <= 7 + parser.max_length
    assert any(p.raw == valid and p.crc_ok for p in got), [p.raw.hex() for p in got]


@FUZZ
@given(st.binary(max_size=300))
def test_the_bus_answers_a_ping_after_garbage(garbage: bytes) -> None:
    emu = make_emulator()
    emu.serve_bytes(garbage)
    out = emu.serve_bytes(build_instruction(1, Inst.PING))
    assert (1, True) in status_packets(out)


@pytest.mark.parametrize("overlap", [1, 2, 3, 4])
@pytest.mark.parametrize("body_len", [3, 10])
def test_a_lying_length_ending_inside_the_next_header_does_not_swallow_it(body_len: int, overlap: int) -> None:
    """Regression (found by fuzzing): a cut-short packet whose claimed length ended one or two
    bytes into the next packet's header took those bytes as its CRC and the next packet was lost."""
    parser = PacketParser()
    valid = build_instruction(1, Inst.READ, bytes((132, 0, 4, 0)))
    fake = HEADER + b"\x01" + struct.pack("<H", body_len + overlap) + bytes(range(1, body_len + 1))
    got = parser.feed(fake) + parser.feed(valid)
    assert [p.raw for p in got if p.crc_ok] == [valid]
    assert parser.pending == 0


def test_a_valid_packet_whose_crc_looks_like_a_header_start_is_kept() -> None:
    """The other side of that rule: a whole packet with a valid CRC stays one packet even when its
    last bytes and the next ones read FF FF FD 00."""
    found: dict[int, bytes] = {}
    for v in range(1 << 20):  # Write packets to ID 1 whose CRC reads FF FF, or ends in FF
        pkt = build_instruction(1, Inst.WRITE, struct.pack("<HI", 116, v))
        if pkt[-2:] == b"\xff\xff":
            found.setdefault(2, pkt)
        elif pkt[-1:] == b"\xff":
            found.setdefault(1, pkt)
        if len(found) == 2:
            break
    assert len(found) == 2
    ping = build_instruction(1, Inst.PING)
    for overlap, pkt in found.items():
        tail = HEADER[overlap:]  # with the packet's last bytes, they read FF FF FD 00
        got = PacketParser().feed(pkt + tail + ping)
        assert [p.raw for p in got if p.crc_ok] == [pkt, ping]


def test_a_fast_read_of_an_impossible_length_does_not_kill_the_bus() -> None:
    """Regression (found by the 50 000-example run): a Fast Sync Read of 65531 bytes at address 7
    failed (Access error) and the emulator built a zero-filled slot of the asked length, which no
    status packet can hold; the ValueError would have stopped the serving thread (a silent bus)."""
    emu = make_emulator()
    before = identity(emu)
    out = emu.serve_bytes(
        bytes.fromhex("fffffd000103000119 4e".replace(" ", "")) + bytes.fromhex("fffffd00fe08008a0700fbff017fbd")
    )
    assert (1, True) in status_packets(out)  # the ping; the impossible read answers with its error
    fast = [p for p in PacketParser().feed(out) if p.dxl_id == BROADCAST_ID]
    assert fast and fast[0].crc_ok and fast[0].params[0] & 0x7F == 7  # ACCESS error in the slot
    check_consistent(emu, before)


def test_fast_reads_answer_each_servo_once_even_when_listed_many_times() -> None:
    emu = make_emulator()
    ids = bytes([1] * 300 + [2] * 300)
    for inst, params in (
        (Inst.FAST_SYNC_READ, struct.pack("<HH", 132, 4) + ids),
        (Inst.FAST_BULK_READ, b"".join(bytes((i,)) + struct.pack("<HH", 132, 4) for i in ids[:100] + ids[300:400])),
    ):
        out = emu.serve_bytes(build_instruction(BROADCAST_ID, inst, params))
        fast = [p for p in PacketParser().feed(out) if p.dxl_id == BROADCAST_ID]
        assert len(fast) == 1 and fast[0].crc_ok
        assert len(fast[0].params) == 2 * (2 + 4 + 2) - 2  # (ERR ID DATA CRC) x 2, the last CRC is the packet's
    assert emu.stats["oversized_answers"] == 0


def test_huge_length_field_does_not_make_the_parser_wait() -> None:
    """FF FF FD 00 | ID | FF FF: the parser drops it at once and parses what follows."""
    parser = PacketParser()
    valid = build_instruction(2, Inst.PING)
    got = parser.feed(HEADER + b"\x01\xff\xff" + b"\x00" * 100 + valid)
    assert [p.raw for p in got] == [valid]
    assert parser.pending == 0


@settings(
    max_examples=min(EXAMPLES, 25),
    deadline=timedelta(seconds=5),
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@given(garbage=st.binary(min_size=1, max_size=200))
def test_sdk_over_the_pty_after_garbage(garbage: bytes) -> None:
    """The real dynamixel-sdk over the real pty: garbage on the wire, then a ping that works."""
    with make_emulator() as emu:
        port = SimPort(emu.port_path)
        assert port.openPort() and port.setBaudRate(57600)
        try:
            port.writePort(list(garbage))
            ph = PacketHandler(2.0)
            for _ in range(3):  # the first ping may be taken as the rest of a lying header
                model, result, _error = ph.ping(port, 1)
                if result == COMM_SUCCESS:
                    break
            assert result == COMM_SUCCESS, ph.getTxRxResult(result)
            assert model == emu.servo(1).get("model_number")
            assert emu.last_error is None
        finally:
            port.closePort()
