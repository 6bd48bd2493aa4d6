"""One emulated servo's control table: raw memory, register rules, resets.

The memory is a bytearray laid out exactly like the model's control table
(agents/dynamixel/table.py). Reads return raw bytes (gaps read as 0, Indirect Data
reads the bytes its Indirect Address points at). Writes are validated as a whole
before anything is applied, with the status error a real X-series servo returns:

- a byte that belongs to no register, or a read-only register -> ACCESS;
- an EEPROM register while Torque Enable is 1 -> ACCESS;
- a write that covers only part of a register -> DATA_LENGTH;
- a value outside the register's static range (or an invalid Operating Mode or
  Baud Rate value) -> DATA_RANGE;
- Goal PWM / Goal Current / Goal Velocity beyond PWM / Current / Velocity Limit, or
  Goal Position outside Min/Max Position Limit in Position mode (3) -> DATA_LIMIT;
- any goal register while the Bus Watchdog error is latched (address 98 reads -1)
  -> DATA_RANGE.

A change of Operating Mode resets the profiles, Goal PWM / Goal Current and the gains;
power-on (and reboot, factory reset) Goal PWM / Goal Current are the limits. Physics-facing
values (Present Position, ...) are packed into the memory by the bus physics just before they
are read, which also sets Goal Position to Present Position at power-on and torque-on; see
agents/sim/physics.py. What each rule follows in the e-Manual: docs/emulator.md.
"""

from __future__ import annotations

import struct

from agents.dynamixel.modes import OperatingMode
from agents.dynamixel.table import BAUD_RATES, MotorModel, Register, StatusError

_VALID_MODES = frozenset(int(m) for m in OperatingMode)
_NO_CURRENT_MODES = frozenset({int(OperatingMode.CURRENT), int(OperatingMode.CURRENT_BASED_POSITION)})
_POSITION_MODE = int(OperatingMode.POSITION)
_GOALS = ("goal_pwm", "goal_current", "goal_velocity", "goal_position")
_MODE_RESET_TO_DEFAULT = (
    "velocity_i_gain",
    "velocity_p_gain",
    "position_d_gain",
    "position_i_gain",
    "position_p_gain",
    "feedforward_2nd_gain",
    "feedforward_1st_gain",
    "profile_acceleration",
    "profile_velocity",
)
_MODE_RESET_HI = 120  # the mode-change resets reach up to Profile Velocity (112..115)
_FMT = {(1, False): "<B", (1, True): "<b", (2, False): "<H", (2, True): "<h", (4, False): "<I", (4, True): "<i"}


class Servo:
    """Control-table state of one servo on the emulated bus."""

    def __init__(self, model: MotorModel, dxl_id: int, baud_value: int) -> None:
        self.model = model
        end = max(r.address + r.size for r in model.registers.values())
        self.mem = bytearray(end)
        self._owner: list[Register | None] = [None] * end
        for r in model.registers.values():
            for a in range(r.address, r.address + r.size):
                self._owner[a] = r
        self._indirect: dict[int, int] = {}  # Indirect Data address -> its Indirect Address register address
        for r in model.registers.values():
            if r.name.startswith("indirect_data_"):
                k = r.name.rsplit("_", 1)[1]
                self._indirect[r.address] = model.registers[f"indirect_address_{k}"].address
        self._indirect_lo = min(self._indirect) if self._indirect else end
        self.registered: tuple[int, bytes] | None = None
        """The Reg Write waiting for Action: (address, data)."""
        self.frozen = False
        self.factory_reset(0xFF)
        self.set("id", dxl_id)
        self.set("baud_rate", baud_value)

    # ---- raw access -------------------------------------------------------------
    def get(self, name: str) -> int:
        r = self.model.registers[name]
        return struct.unpack_from(_FMT[(r.size, r.signed)], self.mem, r.address)[0]

    def set(self, name: str, value: int) -> None:
        """Store ``value`` without any check (emulator-internal)."""
        r = self.model.registers[name]
        struct.pack_into(_FMT[(r.size, r.signed)], self.mem, r.address, int(value))

    @property
    def dxl_id(self) -> int:
        return self.mem[7]

    @property
    def baud_bps(self) -> int:
        return BAUD_RATES.get(self.mem[8], 0)

    @property
    def torque_on(self) -> bool:
        return self.mem[64] == 1

    @property
    def status_return_level(self) -> int:
        return self.mem[68]

    @property
    def return_delay_s(self) -> float:
        return self.mem[9] * 2e-6

    @property
    def hardware_error(self) -> int:
        return self.mem[70]

    # ---- resets -----------------------------------------------------------------
    def factory_reset(self, option: int) -> None:
        """0xFF: everything; 0x01: all but ID; 0x02: all but ID and Baud Rate."""
        keep_id, keep_baud = self.mem[7], self.mem[8]
        self.mem[:] = bytes(len(self.mem))
        for r in self.model.registers.values():
            struct.pack_into(_FMT[(r.size, r.signed)], self.mem, r.address, r.default)
        if option in (0x01, 0x02):
            self.mem[7] = keep_id
        if option == 0x02:
            self.mem[8] = keep_baud
        self._power_on_goals()
        self.registered = None

    def reboot(self) -> None:
        """RAM back to defaults (EEPROM kept), hardware error cleared, torque off."""
        for r in self.model.registers.values():
            if r.area == "RAM":
                struct.pack_into(_FMT[(r.size, r.signed)], self.mem, r.address, r.default)
        self._power_on_goals()
        self.registered = None

    def _power_on_goals(self) -> None:
        """Goal PWM / Goal Current start at PWM / Current Limit (the values the mode-change rule
        resets them to). Goal Position starts at Present Position: the bus physics sets it, it knows
        the position (:meth:`agents.sim.physics.BusPhysics.hold_position`)."""
        self.set("goal_pwm", self.get("pwm_limit"))
        if "goal_current" in self.model.registers:
            self.set("goal_current", self.get("current_limit"))

    def _mode_changed(self, lo: int, hi: int) -> None:
        """Operating Mode changed (e-Manual, Operating Mode (11) note): gains back to their defaults,
        Profile Velocity / Acceleration to 0, Goal PWM / Goal Current to PWM / Current Limit.
        A register the same write sets keeps the written value."""
        for name in _MODE_RESET_TO_DEFAULT:
            r = self.model.registers[name]
            if not lo <= r.address < hi:
                self.set(name, r.default)
        for goal, limit in (("goal_pwm", "pwm_limit"), ("goal_current", "current_limit")):
            goal_reg = self.model.registers.get(goal)
            if goal_reg is not None and not lo <= goal_reg.address < hi:
                self.set(goal, self.get(limit))

    # ---- protocol-level access -------------------------------------------------
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """``(error, data)`` for a Read of ``length`` bytes at ``address``."""
        if length == 0:
            return int(StatusError.DATA_LENGTH), b""
        end = address + length
        if address < 0 or end > len(self.mem):
            return int(StatusError.ACCESS), b""
        data = bytes(self.mem[address:end])
        if end > self._indirect_lo and self._indirect:
            buf = bytearray(data)
            for i in range(length):
                ptr = self._indirect.get(address + i)
                if ptr is not None:
                    target = self.mem[ptr] | (self.mem[ptr + 1] << 8)
                    buf[i] = self.mem[target] if target < len(self.mem) else 0
            data = bytes(buf)
        return 0, data

    def check_write(self, address: int, data: bytes) -> int:
        """The status error this write would get (0: it is valid)."""
        end = address + len(data)
        if not data:
            return int(StatusError.DATA_LENGTH)
        if address < 0 or end > len(self.mem):
            return int(StatusError.ACCESS)
        owner = self._owner
        a = address
        torque = self.torque_on
        while a < end:
            ptr = self._indirect.get(a)
            if ptr is not None:  # one byte that lands elsewhere
                target = self.mem[ptr] | (self.mem[ptr + 1] << 8)
                treg = owner[target] if target < len(owner) else None
                if treg is None or treg.access == "R" or (treg.area == "EEPROM" and torque):
                    return int(StatusError.ACCESS)
                a += 1
                continue
            r = owner[a]
            if r is None or r.access == "R":
                return int(StatusError.ACCESS)
            if r.address != a or r.address + r.size > end:
                return int(StatusError.DATA_LENGTH)
            if r.area == "EEPROM" and torque:
                return int(StatusError.ACCESS)
            value = struct.unpack_from(_FMT[(r.size, r.signed)], data, a - address)[0]
            err = self._check_value(r, value, address, data)
            if err:
                return err
            a += r.size
        return 0

    def _pending(self, name: str, address: int, data: bytes) -> int:
        """The value ``name`` will have once this write is applied."""
        r = self.model.registers[name]
        if address <= r.address and r.address + r.size <= address + len(data):
            return struct.unpack_from(_FMT[(r.size, r.signed)], data, r.address - address)[0]
        return self.get(name)

    def _check_value(self, r: Register, value: int, address: int, data: bytes) -> int:
        name = r.name
        if name == "bus_watchdog" and self.get("bus_watchdog") < 0 and value != 0:
            return int(StatusError.DATA_RANGE)  # clear the error (write 0) first
        if name in _GOALS:
            err = self._check_goal(name, value, address, data)
            if err:
                return err
        if r.minimum is not None and value < r.minimum:
            return int(StatusError.DATA_RANGE)
        if r.maximum is not None and value > r.maximum:
            return int(StatusError.DATA_RANGE)
        if name == "operating_mode":
            if value not in _VALID_MODES or (not self.model.measures_current and value in _NO_CURRENT_MODES):
                return int(StatusError.DATA_RANGE)
        elif name == "baud_rate" and value not in BAUD_RATES:
            return int(StatusError.DATA_RANGE)
        return 0

    def _check_goal(self, name: str, value: int, address: int, data: bytes) -> int:
        """Goal registers: the limits of the limit registers (DATA_LIMIT), the watchdog lock."""
        if self.mem[98] > 127:  # Bus Watchdog reads -1: goals are locked
            return int(StatusError.DATA_RANGE)
        if name == "goal_position":
            if self._pending("operating_mode", address, data) == _POSITION_MODE:
                lo = self._pending("min_position_limit", address, data)
                hi = self._pending("max_position_limit", address, data)
                if not lo <= value <= hi:
                    return int(StatusError.DATA_LIMIT)
            return 0
        if name == "goal_pwm" and abs(value) > self._pending("pwm_limit", address, data):
            return int(StatusError.DATA_LIMIT)
        if name == "goal_current" and abs(value) > self._pending("current_limit", address, data):
            return int(StatusError.DATA_LIMIT)
        if name == "goal_velocity" and abs(value) > self._pending("velocity_limit", address, data):
            return int(StatusError.DATA_LIMIT)
        return 0

    def apply_write(self, address: int, data: bytes) -> tuple[int, int]:
        """Store a validated write; return the touched address range [lo, hi) (with the registers
        a change of Operating Mode resets)."""
        end = address + len(data)
        lo, hi = address, end
        mode_before = self.mem[11]
        if end > self._indirect_lo and self._indirect:
            for i, b in enumerate(data):
                a = address + i
                ptr = self._indirect.get(a)
                if ptr is None:
                    self.mem[a] = b
                else:
                    target = self.mem[ptr] | (self.mem[ptr + 1] << 8)
                    self.mem[target] = b
                    lo, hi = min(lo, target), max(hi, target + 1)
        else:
            self.mem[address:end] = data
        if address <= 11 < end and self.mem[11] != mode_before:
            self._mode_changed(address, end)
            hi = max(hi, _MODE_RESET_HI)
        return lo, hi

    def write(self, address: int, data: bytes) -> tuple[int, tuple[int, int] | None]:
        """Validate and apply; ``(error, touched range or None)``."""
        err = self.check_write(address, data)
        if err:
            return err, None
        return 0, self.apply_write(address, data)
