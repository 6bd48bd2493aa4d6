"""The goal encoder (agents/dynamixel/goal_codec.py): the compiled one against the numpy reference,
on every value a caller can hand it, and its refusals."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.dynamixel import goal_codec
from agents.dynamixel.goal_codec import codec, encode_reference

compiled = goal_codec._compiled
needs_core = pytest.mark.skipif(compiled is None, reason="the compiled wire core is not built")

any_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e4, 1e4),
    st.sampled_from([0.5, 1.5, 2.5, -0.5, -2.5]),  # halves: rounded to even in both
)


@st.composite
def cases(draw):
    n = draw(st.integers(1, 8))
    size = draw(st.sampled_from([1, 2, 4]))
    top = {1: 127, 2: 32767, 4: 2**31 - 1}[size]
    stride = draw(st.integers(size, 24))
    first = draw(st.integers(0, 12))
    lo = [float(draw(st.integers(-top, 0))) for _ in range(n)]
    hi = [float(draw(st.integers(0, top))) for _ in range(n)]
    gain = [draw(st.floats(-1e4, 1e4)) for _ in range(n)]
    bias = [draw(st.floats(-1e4, 1e4)) for _ in range(n)]
    values = [draw(any_float) for _ in range(n)]
    before = draw(st.binary(min_size=first + (n - 1) * stride + size, max_size=first + (n - 1) * stride + size + 4))
    return codec(gain, bias, lo, hi, first, stride, size), np.array(values), before


@needs_core
@settings(max_examples=400, deadline=None)
@given(case=cases())
def test_the_compiled_encoder_writes_the_bytes_the_reference_writes(case):
    c, values, before = case
    a = np.frombuffer(before, dtype=np.uint8).copy()
    b = a.copy()
    encode_reference(c, values, a)
    compiled(values, c.gain, c.bias, c.lo, c.hi, b, c.first, c.stride, c.size)
    assert a.tobytes() == b.tobytes()
    # A value that is not finite keeps its joint's bytes; every other byte outside the registers too.
    touched = {c.first + k * c.stride + i for k, v in enumerate(values) if np.isfinite(v) for i in range(c.size)}
    for i, (x, y) in enumerate(zip(before, b.tobytes())):
        if i not in touched:
            assert x == y, f"byte {i} changed"


def test_a_huge_goal_lands_on_the_limit_of_its_own_side():
    c = codec([100.0, 100.0], [0.0, 0.0], [-500.0, -500.0], [500.0, 500.0], 0, 4, 4)
    wire = np.zeros(8, dtype=np.uint8)
    goal_codec.encode(c, np.array([1e300, -1e300]), wire)
    assert np.frombuffer(wire.tobytes(), dtype="<i4").tolist() == [500, -500]


@needs_core
def test_the_compiled_encoder_refuses_what_does_not_fit():
    c = codec([1.0, 1.0], [0.0, 0.0], [-9.0, -9.0], [9.0, 9.0], 0, 4, 4)
    with pytest.raises(ValueError, match="2 items"):
        compiled(np.zeros(3), c.gain, c.bias, c.lo, c.hi, np.zeros(8, np.uint8), 0, 4, 4)
    with pytest.raises(ValueError, match="do not fit"):
        compiled(np.zeros(2), c.gain, c.bias, c.lo, c.hi, np.zeros(7, np.uint8), 0, 4, 4)
    with pytest.raises(ValueError, match="1, 2 or 4"):
        compiled(np.zeros(2), c.gain, c.bias, c.lo, c.hi, np.zeros(8, np.uint8), 0, 4, 3)
    with pytest.raises(ValueError, match="float64"):
        compiled(np.zeros(2, dtype=np.float32), c.gain, c.bias, c.lo, c.hi, np.zeros(8, np.uint8), 0, 4, 4)
    with pytest.raises(BufferError):
        compiled(np.zeros(2), c.gain, c.bias, c.lo, c.hi, b"read-only", 0, 4, 4)
