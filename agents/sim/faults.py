"""Fault injection for the emulated bus (``Emulator.faults``).

Counted faults (drop, corrupt) apply to outgoing status packets, one count per
servo answer (a Fast Sync Read slot counts as that servo's answer). Unplug makes
the whole bus ignore the wire; freeze makes one ID ignore it; overload latches the
Overload bit of Hardware Error Status (torque off until reboot).
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

from agents.dynamixel.table import HardwareError
from agents.errors import IgbtError

if TYPE_CHECKING:  # pragma: no cover
    from agents.sim.emulator import Emulator


class _Counter:
    def __init__(self) -> None:
        self._entries: list[list[int | None]] = []   # [remaining, dxl_id or None]

    def add(self, n: int, dxl_id: int | None) -> None:
        if n < 0:
            raise ValueError(f"count must be >= 0, got {n}")
        if n:
            self._entries.append([n, dxl_id])

    def take(self, dxl_id: int) -> bool:
        for e in self._entries:
            if e[1] is None or e[1] == dxl_id:
                e[0] -= 1  # type: ignore[operator]
                if e[0] == 0:
                    self._entries.remove(e)
                return True
        return False

    def pending(self) -> int:
        return sum(int(e[0]) for e in self._entries)  # type: ignore[arg-type]


class Faults:
    """Switches and counters the emulator consults for every packet."""

    def __init__(self, emulator: Emulator) -> None:
        self._emu = emulator
        self._lock = threading.Lock()
        self._drop = _Counter()
        self._corrupt = _Counter()
        self.unplugged = False
        self.frozen: set[int] = set()
        self.dropped = 0
        self.corrupted = 0

    def drop_next(self, n: int = 1, dxl_id: int | None = None) -> None:
        """The next ``n`` status packets (of ``dxl_id``, or any) are not sent."""
        with self._lock:
            self._drop.add(n, dxl_id)

    def corrupt_next(self, n: int = 1, dxl_id: int | None = None) -> None:
        """The next ``n`` status packets (of ``dxl_id``, or any) go out with a bad CRC."""
        with self._lock:
            self._corrupt.add(n, dxl_id)

    def unplug(self) -> None:
        """The whole bus goes silent (servos keep running their last goals)."""
        self.unplugged = True

    def replug(self, power_cycle: bool = False) -> None:
        """The bus is back; with ``power_cycle`` every servo restarts (RAM to defaults)."""
        if power_cycle:
            self._emu.power_cycle()
        self.unplugged = False

    def overload(self, dxl_id: int) -> None:
        """Latch Overload in that servo's Hardware Error Status and turn its torque off."""
        self._emu.latch_hardware_error(dxl_id, HardwareError.OVERLOAD)

    def freeze(self, dxl_id: int) -> None:
        """That ID stops answering (and executing) anything until unfreeze."""
        self._emu.servo(dxl_id)  # validates the ID
        self.frozen.add(dxl_id)

    def unfreeze(self, dxl_id: int) -> None:
        if dxl_id not in self.frozen:
            raise IgbtError(f"ID {dxl_id} is not frozen; frozen IDs: {sorted(self.frozen)}")
        self.frozen.discard(dxl_id)

    # ---- used by the emulator ----------------------------------------------------
    def take_drop(self, dxl_id: int) -> bool:
        with self._lock:
            hit = self._drop.take(dxl_id)
        self.dropped += hit
        return hit

    def take_corrupt(self, dxl_id: int) -> bool:
        with self._lock:
            hit = self._corrupt.take(dxl_id)
        self.corrupted += hit
        return hit
