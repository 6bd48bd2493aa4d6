"""Fault injection for the emulated bus (``Emulator.faults``), and the one place that maps a
fault's name (``agents.messages.SimFaultName``: a test, ``igbt soak``, the fault channel) to what
it does: :meth:`Faults.apply`.

Counted faults (drop, corrupt) apply to outgoing status packets, one count per
servo answer (a Fast Sync Read slot counts as that servo's answer). Unplug makes
the whole bus ignore the wire; freeze makes one ID ignore it; overload, overheat and
electrical shock latch that bit of Hardware Error Status (torque off until reboot).

The faults act on the bus through the three operations of :class:`Bus` (the emulator
implements them), so this module needs nothing of the emulator.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Protocol

from agents.dynamixel.table import HardwareError
from agents.errors import IgbtError

LATCHED = {
    "overload": HardwareError.OVERLOAD,
    "overheat": HardwareError.OVERHEATING,
    "electrical_shock": HardwareError.ELECTRICAL_SHOCK,
}
"""Faults that latch a Hardware Error Status bit."""


class Bus(Protocol):
    """What the faults need of an emulated bus."""

    def servo(self, dxl_id: int) -> object:
        """The servo with that ID (raises IgbtError naming the IDs there are)."""

    def power_cycle(self) -> None:
        """Every servo restarts."""

    def latch_hardware_error(self, dxl_id: int, bit: HardwareError) -> None:
        """Latch a Hardware Error Status bit (torque off)."""


@dataclass(eq=False)  # identity: take() removes this very entry
class _Entry:
    remaining: int
    dxl_id: int | None  # None: any ID


class _Counter:
    def __init__(self) -> None:
        self._entries: list[_Entry] = []

    def add(self, n: int, dxl_id: int | None) -> None:
        if n < 0:
            raise ValueError(f"count must be >= 0, got {n}")
        if n:
            self._entries.append(_Entry(n, dxl_id))

    def take(self, dxl_id: int) -> bool:
        for e in self._entries:
            if e.dxl_id is None or e.dxl_id == dxl_id:
                e.remaining -= 1
                if e.remaining == 0:
                    self._entries.remove(e)
                return True
        return False

    def pending(self) -> int:
        return sum(e.remaining for e in self._entries)


class Faults:
    """Switches and counters the emulator consults for every packet."""

    def __init__(self, bus: Bus) -> None:
        self._emu = bus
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

    def apply(self, fault: str, dxl_id: int | None = None, count: int = 1, duration_s: float = 0.0) -> None:
        """Inject ``fault`` by its name: ``drop`` / ``corrupt`` the next ``count`` answers (of
        ``dxl_id``, or any), ``unplug``, ``replug``, ``power_cycle``, ``freeze`` (for
        ``duration_s``, or until ``unfreeze``), ``unfreeze``, or latch ``overload`` /
        ``overheat`` / ``electrical_shock`` on ``dxl_id``. A bad name or ID raises IgbtError."""
        if fault == "drop":
            self.drop_next(count, dxl_id)
        elif fault == "corrupt":
            self.corrupt_next(count, dxl_id)
        elif fault == "unplug":
            self.unplug()
        elif fault in ("replug", "power_cycle"):
            self.replug(power_cycle=fault == "power_cycle")
        elif fault in ("freeze", "unfreeze", *LATCHED):
            if dxl_id is None:
                raise IgbtError(f"fault {fault!r} needs the ID of a servo")
            if fault == "freeze":
                self.freeze(dxl_id)
                if duration_s > 0:  # timed here, so the sender's latency does not stretch it
                    timer = threading.Timer(duration_s, self._thaw, (dxl_id,))
                    timer.daemon = True
                    timer.start()
            elif fault == "unfreeze":
                self.unfreeze(dxl_id)
            else:
                self._emu.latch_hardware_error(dxl_id, LATCHED[fault])
        else:
            raise IgbtError(
                f"unknown fault {fault!r}; faults: drop, corrupt, unplug, replug, power_cycle, "
                f"freeze, unfreeze, {', '.join(LATCHED)}"
            )

    def _thaw(self, dxl_id: int) -> None:
        try:
            self.unfreeze(dxl_id)
        except IgbtError:  # already unfrozen by an explicit unfreeze
            pass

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
