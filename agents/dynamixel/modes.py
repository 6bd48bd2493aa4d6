"""Dynamixel X-series Operating Mode values (control-table address 11)."""

from __future__ import annotations

from enum import IntEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from agents.messages import ServoKind


class OperatingMode(IntEnum):
    """Register values of Operating Mode; the names follow the e-Manual."""

    CURRENT = 0
    VELOCITY = 1
    POSITION = 3
    EXTENDED_POSITION = 4
    CURRENT_BASED_POSITION = 5
    PWM = 16

    @property
    def controls_position(self) -> bool:
        """True for the modes whose edge controller closes a position loop."""
        return self in _POSITION_MODES


_POSITION_MODES = frozenset(
    {OperatingMode.POSITION, OperatingMode.EXTENDED_POSITION, OperatingMode.CURRENT_BASED_POSITION}
)


def without_current_control(mode: OperatingMode) -> OperatingMode:
    """The mode a joint that cannot measure or limit current runs instead of ``mode``.

    Current-based position becomes position with Goal PWM as the limit; current
    becomes PWM. The gate is then a PWM fraction (see agents/agent.py).
    """
    return {OperatingMode.CURRENT_BASED_POSITION: OperatingMode.POSITION, OperatingMode.CURRENT: OperatingMode.PWM}.get(
        mode, mode
    )


_FOR_INTENT = {"position": OperatingMode.CURRENT_BASED_POSITION, "current": OperatingMode.CURRENT}
_KIND: dict[int, ServoKind] = {
    OperatingMode.CURRENT: "current",
    OperatingMode.PWM: "current",
    OperatingMode.VELOCITY: "velocity",
    OperatingMode.POSITION: "position",
    OperatingMode.EXTENDED_POSITION: "position",
    OperatingMode.CURRENT_BASED_POSITION: "position",
}


def mode_for(intent: str, measures_current: bool) -> OperatingMode:
    """The Operating Mode that realises a servo intent (agents/messages.py ``ServoIntent``) on one
    joint: ``position`` is current-based position (Goal Current is the limit), ``current`` is
    current mode; a joint without current control runs position / PWM instead."""
    try:
        mode = _FOR_INTENT[intent]
    except KeyError:
        raise ValueError(f"unknown servo intent {intent!r}; valid: {', '.join(_FOR_INTENT)}") from None
    return mode if measures_current else without_current_control(mode)


def kind_of(mode: int) -> ServoKind:
    """What a joint in Operating Mode ``mode`` is set up as (agents/messages.py ``ServoKind``)."""
    return _KIND[mode]  # IntEnum keys: an int looks them up as well
