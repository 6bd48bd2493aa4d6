"""Contiguous register blocks of a bus as numpy structured arrays (one row per motor).

The driver reads one block per tick (Present Current/Load, Velocity, Position,
addresses 126..135) and writes one (the goals, addresses 100..119). A
:class:`Block` lays the named registers out at their table addresses as a numpy
structured dtype, so a Sync Read reply decodes and a Sync Write payload encodes
without per-byte Python loops.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from agents.dynamixel.table import MotorModel, Register
from agents.errors import IgbtError

_FORMATS = {(1, False): "u1", (1, True): "i1", (2, False): "<u2", (2, True): "<i2", (4, False): "<u4", (4, True): "<i4"}


class Block:
    """The registers ``names`` of every model on a bus, spanning [start, start + length)."""

    def __init__(self, models: Sequence[MotorModel], names: Sequence[str]) -> None:
        regs: dict[str, Register] = {}
        for name in names:
            found = {(m.reg(name).address, m.reg(name).size) for m in models if m.has(name)}
            if len(found) > 1:
                raise IgbtError(
                    f"register {name!r} sits at different addresses on the models "
                    f"{sorted({m.name for m in models})}; put them on separate buses"
                )
            owner = next((m for m in models if m.has(name)), None)
            if owner is not None:
                regs[name] = owner.reg(name)
        if not regs:
            raise IgbtError(f"none of the registers {list(names)} exists on {[m.name for m in models]}")
        self.regs = dict(sorted(regs.items(), key=lambda kv: kv[1].address))
        self.start = min(r.address for r in self.regs.values())
        self.length = max(r.address + r.size for r in self.regs.values()) - self.start
        self.dtype = np.dtype(
            {
                "names": list(self.regs),
                "formats": [_FORMATS[(r.size, r.signed)] for r in self.regs.values()],
                "offsets": [r.address - self.start for r in self.regs.values()],
                "itemsize": self.length,
            }
        )
        self.models = list(models)

    def decode(self, data: bytes) -> np.ndarray:
        """Concatenated per-motor bytes -> structured array of shape (n,)."""
        return np.frombuffer(data, dtype=self.dtype)

    def zeros(self, n: int) -> np.ndarray:
        return np.zeros(n, dtype=self.dtype)

    def runs(self, lo: int, hi: int) -> dict[tuple[int, int], list[int]]:
        """Motor rows grouped by the contiguous address runs of [lo, hi) their model has.

        When every model has every register in [lo, hi) this is one group (one Sync
        Write). A model missing a register inside (XL430: no Goal Current) would
        answer Access error to the whole write, so it gets its own runs.
        """
        groups: dict[tuple[int, int], list[int]] = {}
        for k, m in enumerate(self.models):
            runs: list[tuple[int, int]] = []
            for r in self.regs.values():
                if lo <= r.address < hi and m.has(r.name):
                    if runs and runs[-1][1] == r.address:
                        runs[-1] = (runs[-1][0], r.address + r.size)
                    else:
                        runs.append((r.address, r.address + r.size))
            for run in runs:
                groups.setdefault(run, []).append(k)
        return groups


def sync_payload_index(n: int, length: int, rows: Sequence[int], lo: int, hi: int, start: int) -> np.ndarray:
    """Where a Sync Write's parameters ``[ID, data[lo:hi]...]`` per row sit in a bus's wire buffer.

    The buffer holds the ``n`` motor IDs (one byte each) followed by the ``n`` rows of a block of
    ``length`` bytes starting at address ``start``; ``buffer.take(index).tobytes()`` is then the
    whole parameter field, one numpy call a tick.
    """
    out: list[int] = []
    for k in rows:
        row = n + k * length + lo - start
        out += [k, *range(row, row + hi - lo)]
    return np.array(out, dtype=np.intp)
