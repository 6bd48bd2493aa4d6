"""The one table of Dynamixel motor facts, keyed by model name.

Everything the program knows about a servo model lives here: the control table
(address, size, access, EEPROM/RAM area, factory default and valid raw range of
every register), the raw units (position ticks, velocity, current or load, PWM),
and the electromechanical figures from the datasheets (stall torque and current,
no-load speed at the nominal voltage, hence the torque constant). The bus driver
and the emulator read this table; nothing else branches on model names.

Sources: the ROBOTIS e-Manual control-table pages of each model (X-series,
Protocol 2.0, current firmware) and their specification tables. Register names
are the snake_case of the e-Manual names ("Goal Position" -> ``goal_position``,
"Secondary(Shadow) ID" -> ``secondary_id``, "Protocol Type" -> ``protocol_type``).
Where a model has no current sensing (XL430-W250), address 126 is
``present_load`` (0.1 % of the maximum torque) and there is no ``current_limit``
or ``goal_current``.
"""

from __future__ import annotations

import enum
import math
from typing import TypedDict

import msgspec

from agents.errors import IgbtError

__all__ = [
    "BAUD_RATES",
    "MODELS",
    "STATUS_ALERT_BIT",
    "HardwareError",
    "MotorModel",
    "Register",
    "StatusError",
    "get_model",
    "model_by_number",
]


class Register(msgspec.Struct, frozen=True):
    """One control-table entry of one model."""

    name: str
    """snake_case of the e-Manual name: "goal_position", "present_current", ..."""
    address: int
    size: int
    """Bytes: 1, 2 or 4 (little endian on the wire)."""
    access: str
    """"R" (read only) or "RW"."""
    area: str
    """"EEPROM" (writable only while torque is off) or "RAM"."""
    default: int = 0
    """Factory default, raw."""
    signed: bool = False
    """Two's complement on the wire."""
    minimum: int | None = None
    """Smallest valid raw value where the e-Manual gives one (static part of the range)."""
    maximum: int | None = None
    """Largest valid raw value where the e-Manual gives one (static part of the range)."""


class MotorModel(msgspec.Struct, frozen=True):
    """Facts about one servo model."""

    name: str
    model_number: int
    registers: dict[str, Register]
    position_ticks_per_rev: int
    position_zero_tick: int
    """The tick that is 0 rad."""
    velocity_unit_rad_s: float
    """One raw velocity unit (0.229 rev/min) in rad/s."""
    current_unit_a: float | None
    """One raw current unit in A; None when the model has no current sensing."""
    load_unit_percent: float | None
    """One raw Present Load unit in % of maximum torque (models without current sensing)."""
    pwm_unit_percent: float
    pwm_max_raw: int
    torque_constant_n_m_per_a: float
    """Stall torque / stall current at the nominal voltage (output shaft, through the gearbox)."""
    stall_torque_n_m: float
    stall_current_a: float
    nominal_voltage_v: float
    no_load_speed_rad_s: float
    fast_sync_read_min_firmware: int
    """First firmware version that answers Fast Sync Read (0x8A) / Fast Bulk Read (0x9A)."""
    default_firmware: int
    """Firmware Version the emulator reports."""

    def reg(self, name: str) -> Register:
        """The register called ``name``; IgbtError naming the model and the valid names otherwise."""
        try:
            return self.registers[name]
        except KeyError:
            valid = ", ".join(sorted(self.registers))
            raise IgbtError(f"{self.name} has no register {name!r}; valid registers: {valid}") from None

    def has(self, name: str) -> bool:
        """True when the model's control table has a register called ``name``."""
        return name in self.registers

    def register_at(self, address: int) -> Register | None:
        """The register that starts at ``address``, or None."""
        return _by_address(self).get(address)

    @property
    def measures_current(self) -> bool:
        """True when the model reports Present Current (else Present Load)."""
        return self.current_unit_a is not None

    @property
    def radians_per_tick(self) -> float:
        return 2.0 * math.pi / self.position_ticks_per_rev


_ADDRESS_CACHE: dict[str, dict[int, Register]] = {}


def _by_address(model: MotorModel) -> dict[int, Register]:
    table = _ADDRESS_CACHE.get(model.name)
    if table is None:
        table = {r.address: r for r in model.registers.values()}
        _ADDRESS_CACHE[model.name] = table
    return table


class HardwareError(enum.IntFlag):
    """Bits of Hardware Error Status (address 70) and of Shutdown (address 63)."""

    INPUT_VOLTAGE = 1 << 0
    OVERHEATING = 1 << 2
    MOTOR_ENCODER = 1 << 3
    ELECTRICAL_SHOCK = 1 << 4
    OVERLOAD = 1 << 5


class StatusError(enum.IntEnum):
    """The error field of a status packet, low 7 bits."""

    RESULT_FAIL = 1
    INSTRUCTION = 2
    CRC = 3
    DATA_RANGE = 4
    DATA_LENGTH = 5
    DATA_LIMIT = 6
    ACCESS = 7


STATUS_ALERT_BIT = 0x80
"""Set in the status error byte while a hardware error is latched (read address 70)."""

BAUD_RATES: dict[int, int] = {
    0: 9_600,
    1: 57_600,
    2: 115_200,
    3: 1_000_000,
    4: 2_000_000,
    5: 3_000_000,
    6: 4_000_000,
    7: 4_500_000,
}
"""Baud Rate register (address 8) value -> bits per second."""

_RPM = 2.0 * math.pi / 60.0
_VELOCITY_UNIT_RAD_S = 0.229 * _RPM
_POSITION_EXT = 1_048_575  # goal position range in extended position mode


def _r(
    name: str,
    address: int,
    size: int,
    access: str = "RW",
    default: int = 0,
    signed: bool = False,
    minimum: int | None = None,
    maximum: int | None = None,
) -> Register:
    return Register(
        name=name,
        address=address,
        size=size,
        access=access,
        area="EEPROM" if address < 64 else "RAM",
        default=default,
        signed=signed,
        minimum=minimum,
        maximum=maximum,
    )


class _Spec(msgspec.Struct, frozen=True, kw_only=True):
    """Per-model differences fed to the common X-series table builder."""

    name: str
    model_number: int
    current_unit_a: float | None
    current_limit: int | None  # default and maximum of Current Limit(38); None: no register
    velocity_limit: int
    velocity_limit_max: int
    temperature_limit: int
    max_voltage: int  # defaults of Max/Min Voltage Limit (0.1 V)
    min_voltage: int
    voltage_range: tuple[int, int]
    max_baud_value: int
    shutdown: int
    velocity_i: int
    velocity_p: int
    position_d: int
    position_i: int
    position_p: int
    stall_torque_n_m: float
    stall_current_a: float
    nominal_voltage_v: float
    no_load_rpm: float
    indirect_count_low: int  # indirect address/data pairs in the first block
    indirect_data_low: int  # address of Indirect Data 1
    indirect_high: bool  # second block (Indirect Address 29..56 at 578/634)
    startup_configuration: bool = False
    pwm_slope: int | None = None
    backup_ready: bool = False
    external_ports: bool = False
    default_firmware: int = 48
    fast_min_firmware: int = 45


def _build(spec: _Spec) -> MotorModel:
    regs: list[Register] = [
        _r("model_number", 0, 2, "R", spec.model_number),
        _r("model_information", 2, 4, "R"),
        _r("firmware_version", 6, 1, "R", spec.default_firmware),
        _r("id", 7, 1, default=1, minimum=0, maximum=252),
        _r("baud_rate", 8, 1, default=1, minimum=0, maximum=spec.max_baud_value),
        _r("return_delay_time", 9, 1, default=250, minimum=0, maximum=254),
        _r("drive_mode", 10, 1, default=0, minimum=0, maximum=13),
        _r("operating_mode", 11, 1, default=3, minimum=0, maximum=16),
        _r("secondary_id", 12, 1, default=255, minimum=0, maximum=255),
        _r("protocol_type", 13, 1, default=2, minimum=1, maximum=2),
        _r("homing_offset", 20, 4, default=0, signed=True, minimum=-1_044_479, maximum=1_044_479),
        _r("moving_threshold", 24, 4, default=10, minimum=0, maximum=1023),
        _r("temperature_limit", 31, 1, default=spec.temperature_limit, minimum=0, maximum=100),
        _r(
            "max_voltage_limit",
            32,
            2,
            default=spec.max_voltage,
            minimum=spec.voltage_range[0],
            maximum=spec.voltage_range[1],
        ),
        _r(
            "min_voltage_limit",
            34,
            2,
            default=spec.min_voltage,
            minimum=spec.voltage_range[0],
            maximum=spec.voltage_range[1],
        ),
        _r("pwm_limit", 36, 2, default=885, minimum=0, maximum=885),
        _r("velocity_limit", 44, 4, default=spec.velocity_limit, minimum=0, maximum=spec.velocity_limit_max),
        _r("max_position_limit", 48, 4, default=4095, minimum=0, maximum=4095),
        _r("min_position_limit", 52, 4, default=0, minimum=0, maximum=4095),
        _r("shutdown", 63, 1, default=spec.shutdown, minimum=0, maximum=255),
        _r("torque_enable", 64, 1, default=0, minimum=0, maximum=1),
        _r("led", 65, 1, default=0, minimum=0, maximum=1),
        _r("status_return_level", 68, 1, default=2, minimum=0, maximum=2),
        _r("registered_instruction", 69, 1, "R", 0),
        _r("hardware_error_status", 70, 1, "R", 0),
        _r("velocity_i_gain", 76, 2, default=spec.velocity_i, minimum=0, maximum=16383),
        _r("velocity_p_gain", 78, 2, default=spec.velocity_p, minimum=0, maximum=16383),
        _r("position_d_gain", 80, 2, default=spec.position_d, minimum=0, maximum=16383),
        _r("position_i_gain", 82, 2, default=spec.position_i, minimum=0, maximum=16383),
        _r("position_p_gain", 84, 2, default=spec.position_p, minimum=0, maximum=16383),
        _r("feedforward_2nd_gain", 88, 2, default=0, minimum=0, maximum=16383),
        _r("feedforward_1st_gain", 90, 2, default=0, minimum=0, maximum=16383),
        # Bus Watchdog reads -1 (0xFF) while its error is latched; clients write 0..127.
        _r("bus_watchdog", 98, 1, default=0, signed=True, minimum=0, maximum=127),
        # Goal PWM/Current/Velocity/Position: the dynamic range (+-limit register, position
        # limits) is applied by whoever writes; the static bounds here are the widest ones.
        _r("goal_pwm", 100, 2, default=0, signed=True, minimum=-885, maximum=885),
        _r(
            "goal_velocity",
            104,
            4,
            default=0,
            signed=True,
            minimum=-spec.velocity_limit_max,
            maximum=spec.velocity_limit_max,
        ),
        _r("profile_acceleration", 108, 4, default=0, minimum=0, maximum=32767),
        _r("profile_velocity", 112, 4, default=0, minimum=0, maximum=32767),
        _r("goal_position", 116, 4, default=0, signed=True, minimum=-_POSITION_EXT, maximum=_POSITION_EXT),
        _r("realtime_tick", 120, 2, "R", 0, minimum=0, maximum=32767),
        _r("moving", 122, 1, "R", 0),
        _r("moving_status", 123, 1, "R", 0),
        _r("present_pwm", 124, 2, "R", 0, signed=True),
        _r("present_velocity", 128, 4, "R", 0, signed=True),
        _r("present_position", 132, 4, "R", 0, signed=True),
        _r("velocity_trajectory", 136, 4, "R", 0, signed=True),
        _r("position_trajectory", 140, 4, "R", 0, signed=True),
        _r("present_input_voltage", 144, 2, "R", 0),
        _r("present_temperature", 146, 1, "R", 0),
    ]
    if spec.current_limit is not None:
        regs += [
            _r("current_limit", 38, 2, default=spec.current_limit, minimum=0, maximum=spec.current_limit),
            _r("goal_current", 102, 2, default=0, signed=True, minimum=-spec.current_limit, maximum=spec.current_limit),
            _r("present_current", 126, 2, "R", 0, signed=True),
        ]
    else:
        regs.append(_r("present_load", 126, 2, "R", 0, signed=True, minimum=-1000, maximum=1000))
    if spec.startup_configuration:
        regs.append(_r("startup_configuration", 60, 1, default=0, minimum=0, maximum=3))
    if spec.pwm_slope is not None:
        regs.append(_r("pwm_slope", 62, 1, default=spec.pwm_slope, minimum=1, maximum=255))
    if spec.backup_ready:
        regs.append(_r("backup_ready", 147, 1, "R", 0, minimum=0, maximum=1))
    if spec.external_ports:
        for k in range(3):
            regs.append(_r(f"external_port_mode_{k + 1}", 56 + k, 1, default=3, minimum=0, maximum=3))
            regs.append(_r(f"external_port_data_{k + 1}", 152 + 2 * k, 2, default=0))
    # Indirect addresses: Indirect Address k points at the address Indirect Data k aliases.
    n_low, data_low = spec.indirect_count_low, spec.indirect_data_low
    top = 661 if spec.indirect_high else data_low + n_low - 1
    for k in range(n_low):
        regs.append(_r(f"indirect_address_{k + 1}", 168 + 2 * k, 2, default=data_low + k, minimum=64, maximum=top))
        regs.append(_r(f"indirect_data_{k + 1}", data_low + k, 1, default=0, minimum=0, maximum=255))
    if spec.indirect_high:
        for k in range(28):
            regs.append(_r(f"indirect_address_{29 + k}", 578 + 2 * k, 2, default=634 + k, minimum=64, maximum=661))
            regs.append(_r(f"indirect_data_{29 + k}", 634 + k, 1, default=0, minimum=0, maximum=255))

    registers = {r.name: r for r in sorted(regs, key=lambda r: r.address)}
    return MotorModel(
        name=spec.name,
        model_number=spec.model_number,
        registers=registers,
        position_ticks_per_rev=4096,
        position_zero_tick=2048,
        velocity_unit_rad_s=_VELOCITY_UNIT_RAD_S,
        current_unit_a=spec.current_unit_a,
        load_unit_percent=None if spec.current_unit_a is not None else 0.1,
        pwm_unit_percent=0.113,
        pwm_max_raw=885,
        torque_constant_n_m_per_a=spec.stall_torque_n_m / spec.stall_current_a,
        stall_torque_n_m=spec.stall_torque_n_m,
        stall_current_a=spec.stall_current_a,
        nominal_voltage_v=spec.nominal_voltage_v,
        no_load_speed_rad_s=spec.no_load_rpm * _RPM,
        fast_sync_read_min_firmware=spec.fast_min_firmware,
        default_firmware=spec.default_firmware,
    )


class _Family(TypedDict):
    """The :class:`_Spec` fields a motor family shares."""

    indirect_count_low: int
    indirect_data_low: int
    indirect_high: bool
    max_baud_value: int


class _X430Family(_Family):
    startup_configuration: bool
    backup_ready: bool


class _X330Family(_Family):
    default_firmware: int
    fast_min_firmware: int


# Current X430/X540 firmware also has Startup Configuration (60) and Backup Ready (147).
_X430: _X430Family = {
    "indirect_count_low": 28,
    "indirect_data_low": 224,
    "indirect_high": True,
    "max_baud_value": 7,
    "startup_configuration": True,
    "backup_ready": True,
}
# Fast Sync/Bulk Read: X430/X540 firmware v45, XL330/XC330 v46 (the release that added them).
_X330: _X330Family = {
    "indirect_count_low": 20,
    "indirect_data_low": 208,
    "indirect_high": False,
    "max_baud_value": 6,
    "default_firmware": 52,
    "fast_min_firmware": 46,
}

_SPECS = [
    # XM430-W350: 4.1 N*m, 2.3 A, 46 rev/min at 12.0 V.
    _Spec(
        name="XM430-W350",
        model_number=1020,
        current_unit_a=0.00269,
        current_limit=1193,
        velocity_limit=200,
        velocity_limit_max=1023,
        temperature_limit=80,
        max_voltage=160,
        min_voltage=95,
        voltage_range=(95, 160),
        shutdown=52,
        velocity_i=1920,
        velocity_p=100,
        position_d=0,
        position_i=0,
        position_p=800,
        stall_torque_n_m=4.1,
        stall_current_a=2.3,
        nominal_voltage_v=12.0,
        no_load_rpm=46.0,
        **_X430,
    ),
    # XM430-W210: 3.0 N*m, 2.3 A, 77 rev/min at 12.0 V.
    _Spec(
        name="XM430-W210",
        model_number=1030,
        current_unit_a=0.00269,
        current_limit=1193,
        velocity_limit=330,
        velocity_limit_max=1023,
        temperature_limit=80,
        max_voltage=160,
        min_voltage=95,
        voltage_range=(95, 160),
        shutdown=52,
        velocity_i=1920,
        velocity_p=100,
        position_d=0,
        position_i=0,
        position_p=800,
        stall_torque_n_m=3.0,
        stall_current_a=2.3,
        nominal_voltage_v=12.0,
        no_load_rpm=77.0,
        **_X430,
    ),
    # XM540-W270: 10.6 N*m, 4.4 A, 30 rev/min at 12.0 V.
    _Spec(
        name="XM540-W270",
        model_number=1120,
        current_unit_a=0.00269,
        current_limit=2047,
        velocity_limit=128,
        velocity_limit_max=1023,
        temperature_limit=80,
        max_voltage=160,
        min_voltage=95,
        voltage_range=(95, 160),
        shutdown=52,
        velocity_i=1920,
        velocity_p=100,
        position_d=0,
        position_i=0,
        position_p=800,
        stall_torque_n_m=10.6,
        stall_current_a=4.4,
        nominal_voltage_v=12.0,
        no_load_rpm=30.0,
        external_ports=True,
        **_X430,
    ),
    # XL430-W250: 1.4 N*m, 1.3 A, 57 rev/min at 11.1 V (recommended voltage); no current sensing.
    _Spec(
        name="XL430-W250",
        model_number=1060,
        current_unit_a=None,
        current_limit=None,
        velocity_limit=265,
        velocity_limit_max=1023,
        temperature_limit=72,
        max_voltage=140,
        min_voltage=60,
        voltage_range=(60, 140),
        shutdown=52,
        velocity_i=1000,
        velocity_p=100,
        position_d=4000,
        position_i=0,
        position_p=640,
        stall_torque_n_m=1.4,
        stall_current_a=1.3,
        nominal_voltage_v=11.1,
        no_load_rpm=57.0,
        **_X430,
    ),
    # XL330-M288: 0.52 N*m, 1.47 A, 103 rev/min at 5.0 V.
    _Spec(
        name="XL330-M288",
        model_number=1200,
        current_unit_a=0.001,
        current_limit=1750,
        velocity_limit=445,
        velocity_limit_max=2047,
        temperature_limit=70,
        max_voltage=70,
        min_voltage=35,
        voltage_range=(31, 70),
        shutdown=53,
        velocity_i=1600,
        velocity_p=180,
        position_d=0,
        position_i=0,
        position_p=400,
        stall_torque_n_m=0.52,
        stall_current_a=1.47,
        nominal_voltage_v=5.0,
        no_load_rpm=103.0,
        startup_configuration=True,
        pwm_slope=140,
        backup_ready=True,
        **_X330,
    ),
    # XL330-M077: 0.215 N*m, 1.47 A, 383 rev/min at 5.0 V.
    _Spec(
        name="XL330-M077",
        model_number=1190,
        current_unit_a=0.001,
        current_limit=1750,
        velocity_limit=1620,
        velocity_limit_max=2047,
        temperature_limit=70,
        max_voltage=70,
        min_voltage=35,
        voltage_range=(31, 70),
        shutdown=53,
        velocity_i=400,
        velocity_p=40,
        position_d=0,
        position_i=400,
        position_p=400,
        stall_torque_n_m=0.215,
        stall_current_a=1.47,
        nominal_voltage_v=5.0,
        no_load_rpm=383.0,
        startup_configuration=True,
        pwm_slope=140,
        backup_ready=True,
        **_X330,
    ),
    # XC330-T288: 0.92 N*m, 0.80 A, 65 rev/min at 11.1 V.
    _Spec(
        name="XC330-T288",
        model_number=1220,
        current_unit_a=0.001,
        current_limit=910,
        velocity_limit=320,
        velocity_limit_max=2047,
        temperature_limit=70,
        max_voltage=140,
        min_voltage=55,
        voltage_range=(55, 140),
        shutdown=52,
        velocity_i=1200,
        velocity_p=40,
        position_d=0,
        position_i=0,
        position_p=900,
        stall_torque_n_m=0.92,
        stall_current_a=0.80,
        nominal_voltage_v=11.1,
        no_load_rpm=65.0,
        startup_configuration=True,
        pwm_slope=255,
        backup_ready=True,
        **_X330,
    ),
]

MODELS: dict[str, MotorModel] = {s.name: _build(s) for s in _SPECS}
"""Every model the project knows, by e-Manual name."""

_BY_NUMBER: dict[int, MotorModel] = {m.model_number: m for m in MODELS.values()}


def get_model(name: str) -> MotorModel:
    """The model called ``name`` (case-insensitive); IgbtError listing the known names otherwise."""
    model = MODELS.get(name) or MODELS.get(name.upper())
    if model is None:
        raise IgbtError(
            f"unknown Dynamixel model {name!r}; known models: {', '.join(MODELS)} (add it to agents/dynamixel/table.py)"
        )
    return model


def model_by_number(model_number: int) -> MotorModel:
    """The model whose Model Number register reads ``model_number``; IgbtError otherwise."""
    model = _BY_NUMBER.get(model_number)
    if model is None:
        known = ", ".join(f"{m.model_number} ({m.name})" for m in MODELS.values())
        raise IgbtError(
            f"unknown Dynamixel model number {model_number}; known: {known} "
            "(add the model to agents/dynamixel/table.py)"
        )
    return model
