"""Decode Hardware Error Status (address 70) bit by bit, with what to do about each bit.

A set bit latches until the motor is rebooted (Reboot instruction or a power
cycle); while any bit in Shutdown (address 63) is set, the motor turns its torque
off. The status packets of such a motor carry the ALERT bit (0x80).
"""

from __future__ import annotations

import msgspec

from agents.dynamixel.table import HardwareError

#: bit -> (short name, what it means, what to do)
_ADVICE: dict[HardwareError, tuple[str, str, str]] = {
    HardwareError.INPUT_VOLTAGE: (
        "input voltage",
        "the supply voltage is outside Min/Max Voltage Limit (addresses 34/32)",
        "check the power supply and its cable (an XM430 wants 12 V, an XL330 5 V), then reboot "
        "the motor; widen the voltage limits only if the supply is really in the motor's range",
    ),
    HardwareError.OVERHEATING: (
        "overheating",
        "the internal temperature exceeded Temperature Limit (address 31)",
        "switch the torque off and let the motor cool, reduce the load or duty cycle (lower "
        "Goal Current / gains, avoid holding against an obstacle), then reboot it",
    ),
    HardwareError.MOTOR_ENCODER: (
        "motor encoder",
        "the motor's encoder does not work properly",
        "reboot the motor; if the bit comes back, check the horn is not forced and contact ROBOTIS "
        "(the motor may need repair)",
    ),
    HardwareError.ELECTRICAL_SHOCK: (
        "electrical shock",
        "an electrical shock hit the circuit, or the supply cannot deliver the current",
        "check the supply's current rating and the daisy-chain wiring and connectors, then reboot the motor",
    ),
    HardwareError.OVERLOAD: (
        "overload",
        "a load above the motor's maximum was applied for a long time",
        "remove the load or the mechanical jam, lower Goal Current / the force scale, then reboot "
        "the motor (DynamixelBus.reboot([id]) or `igbt doctor --reboot-faulted`)",
    ),
}


class HardwareFault(msgspec.Struct, frozen=True):
    """One set bit of Hardware Error Status on one motor, with its advice."""

    joint: str
    dxl_id: int
    bit: int
    name: str
    meaning: str
    fix: str

    def __str__(self) -> str:
        return f"joint {self.joint!r} (ID {self.dxl_id}): {self.name}: {self.meaning}; fix: {self.fix}"


def decode(value: int) -> list[HardwareError]:
    """The known flags set in a raw Hardware Error Status value, lowest bit first."""
    return [flag for flag in _ADVICE if value & flag]


def unknown_bits(value: int) -> int:
    """Bits of ``value`` that no known flag explains (reserved bits)."""
    known = 0
    for flag in _ADVICE:
        known |= int(flag)
    return int(value) & ~known & 0xFF


def faults(joint: str, dxl_id: int, value: int) -> list[HardwareFault]:
    """Every set bit of one motor's Hardware Error Status as a HardwareFault."""
    out = []
    for flag in decode(value):
        name, meaning, fix = _ADVICE[flag]
        out.append(
            HardwareFault(
                joint=joint, dxl_id=dxl_id, bit=int(flag).bit_length() - 1, name=name, meaning=meaning, fix=fix
            )
        )
    extra = unknown_bits(value)
    if extra:
        out.append(
            HardwareFault(
                joint=joint,
                dxl_id=dxl_id,
                bit=extra.bit_length() - 1,
                name=f"unknown bits 0x{extra:02x}",
                meaning="reserved bits of Hardware Error Status are set",
                fix="reboot the motor; check the model in the config matches",
            )
        )
    return out


def short_names(value: int) -> str:
    """Comma-separated names of the set bits, or "-" when none (for tables)."""
    names = [_ADVICE[f][0] for f in decode(value)]
    if unknown_bits(value):
        names.append(f"0x{unknown_bits(value):02x}")
    return ", ".join(names) if names else "-"


def describe(joint: str, dxl_id: int, value: int) -> str:
    """Human-readable multi-line report for one motor, "" when no bit is set."""
    return "\n".join(str(f) for f in faults(joint, dxl_id, value))
