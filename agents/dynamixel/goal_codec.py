"""Goals in SI units -> raw register bytes in the bus's wire buffer, one call per register a tick.

A goal register of every joint is encoded the same way: ``round(clamp(value * gain + bias, lo,
hi))``, rounded half to even, stored little-endian at its place in the bus's wire buffer (the IDs,
then one row of the goal block per motor: agents/dynamixel/bus.py). The gain and bias come from
agents/dynamixel/units.py (``JointUnits.goal_scale``), the bounds from the motors' limits, and
they are clamped in floating point before the integer conversion, so a huge finite goal lands on
the limit of its own side. A value that is not finite (NaN, an infinity) keeps that joint's
previous goal.

:func:`encode` is compiled (agents/dynamixel/_wire_core.c: about 1 us for all the joints, where
the numpy chain cost about 20) when it is built, else :func:`encode_reference`, which is also the
reference the tests compare it with (tests/test_dynamixel_goal_codec.py). ``IGBT_WIRE_CORE=python``
picks the reference, as for the CRC.
"""

from __future__ import annotations

import logging
import os
from typing import Any, NamedTuple

import numpy as np

from agents.dynamixel.crc import CORE_ENV

log = logging.getLogger(__name__)


class GoalCodec(NamedTuple):
    """How one goal register of every joint lands in the wire buffer."""

    gain: np.ndarray
    """Raw units per SI unit, per joint (float64)."""
    bias: np.ndarray
    """Raw value at 0 SI units, per joint (float64)."""
    lo: np.ndarray
    """Least raw value, per joint (float64)."""
    hi: np.ndarray
    """Greatest raw value, per joint (float64)."""
    first: int
    """Byte offset of joint 0's register in the wire buffer."""
    stride: int
    """Bytes from one joint's register to the next (the goal block's length)."""
    size: int
    """The register's width: 1, 2 or 4 bytes."""


def codec(gain, bias, lo, hi, first: int, stride: int, size: int) -> GoalCodec:
    """A :class:`GoalCodec` with its arrays as contiguous float64 (what the compiled encoder takes)."""

    def f64(a) -> np.ndarray:
        return np.ascontiguousarray(a, dtype=np.float64)

    return GoalCodec(f64(gain), f64(bias), f64(lo), f64(hi), int(first), int(stride), int(size))


def encode_reference(c: GoalCodec, values: np.ndarray, wire: np.ndarray) -> None:
    """:func:`encode` in numpy."""
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    with np.errstate(over="ignore", invalid="ignore"):  # a huge goal: an infinity, clamped below
        raw = np.rint(np.minimum(np.maximum(np.where(ok, v, 0.0) * c.gain + c.bias, c.lo), c.hi)).astype(np.int64)
    for k in np.flatnonzero(ok).tolist():
        at = c.first + k * c.stride
        wire[at : at + c.size] = np.frombuffer(int(raw[k]).to_bytes(c.size, "little", signed=True), dtype=np.uint8)


def _pick() -> Any:
    if os.environ.get(CORE_ENV, "auto") == "python":
        return None
    try:
        from agents.dynamixel._wire_core import encode_goals
    except ImportError as exc:
        log.warning(
            "the compiled goal encoder (agents/dynamixel/_wire_core.c) does not import (%s): numpy runs "
            "instead, about 20 us a register; reinstall with a C compiler present (make venv)",
            exc,
        )
        return None
    return encode_goals


_compiled = _pick()


def encode(c: GoalCodec, values: np.ndarray, wire: np.ndarray) -> None:
    """Encode ``values`` (one per joint, SI units) into ``wire`` as ``c`` says (non-finite: kept)."""
    if _compiled is None:
        encode_reference(c, values, wire)
        return
    v = values if type(values) is np.ndarray and values.dtype == np.float64 else np.asarray(values, dtype=np.float64)
    _compiled(np.ascontiguousarray(v), c.gain, c.bias, c.lo, c.hi, wire, c.first, c.stride, c.size)
