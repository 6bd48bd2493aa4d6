"""Typed configuration of one Dynamixel bus (msgspec frozen Structs).

The runtime decodes these from a rig's TOML (``msgspec.toml.decode(text,
type=BusConfig)``); tests and tools build them directly. All fields are
keyword-only so the order in a file does not matter.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
from msgspec import Meta

from agents.dynamixel.table import BAUD_RATES
from agents.errors import ConfigError

TWO_PI = 2.0 * math.pi


class JointConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One joint driven by one servo.

    The joint angle is ``q_rad = sign * (motor_rad - offset_rad)`` where
    ``motor_rad`` is the servo's own angle (0 at the model's zero tick, 2048 on
    X-series). So ``offset_rad`` is the motor angle at which the joint reads 0 and
    ``sign=-1`` flips the direction; velocity, current and load follow the sign.
    """

    name: str
    dxl_id: int
    model: str  # a key of agents.dynamixel.table.MODELS, e.g. "XM430-W350"
    min_rad: Annotated[float, Meta(ge=-TWO_PI, le=TWO_PI)] = -math.pi
    """Joint limits (joint frame); goal positions are clamped to them. A rig file must give both
    for every joint (agents.config_checks.check_joint_limits_given); the +-pi default is for
    buses built in code (tests, tools)."""
    max_rad: Annotated[float, Meta(ge=-TWO_PI, le=TWO_PI)] = math.pi
    offset_rad: Annotated[float, Meta(ge=-TWO_PI, le=TWO_PI)] = 0.0
    """Motor angle at joint zero (``igbt calibrate`` writes it in [-pi, pi))."""
    sign: int = 1
    min_firmware: Annotated[int, Meta(ge=0, le=255)] | None = None  # refuse to connect to older firmware
    servos: int = 1
    """Servos driving this joint together: 2 for a joint doubled by a shadow servo (Interbotix's
    Secondary ID), which follows the primary's goals and shares the load. Only the primary is on
    the bus; its current is 1/servos of the joint's, so currents are scaled by this factor."""
    position_p_gain: int | None = None
    """Position P Gain (register 84, raw units as in the e-Manual); None keeps the motor's value.
    Written at connect and after every reboot (the gains live in RAM)."""
    position_i_gain: int | None = None
    position_d_gain: int | None = None

    def position_gains(self) -> dict[str, int]:
        """The configured position gains by register name (only those set)."""
        gains = {
            "position_p_gain": self.position_p_gain,
            "position_i_gain": self.position_i_gain,
            "position_d_gain": self.position_d_gain,
        }
        return {k: v for k, v in gains.items() if v is not None}


class ErrorBudget(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How many transient bus errors (timeouts, CRC) are tolerated.

    Each tick may retry ``retries_per_tick`` times; across ticks at most
    ``max_errors_in_window`` failed attempts within ``window_s`` seconds. Past
    either limit the driver raises a BusCommunicationError.
    """

    retries_per_tick: Annotated[int, Meta(ge=0, le=20)] = 2
    max_errors_in_window: Annotated[int, Meta(ge=0, le=100_000)] = 20
    window_s: Annotated[float, Meta(gt=0.0, le=60.0)] = 1.0


class BusConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One serial port, its baud rate and the joints on it."""

    port: str  # "/dev/ttyUSB0", "/dev/serial/by-id/usb-FTDI_...", a pty
    joints: tuple[JointConfig, ...]
    baud_rate_bps: int = 57600  # the X-series factory default; one of table.BAUD_RATES
    watchdog_ms: int | None = None  # Bus Watchdog (address 98), rounded up to 20 ms units
    error_budget: ErrorBudget = ErrorBudget()
    torque_off_on_close: bool = True
    use_fast_sync_read: bool = True  # False forces plain Sync Read
    probe_other_baud_rates: bool = True  # on "nothing answers", look for the rate that does
    ping_retries: Annotated[int, Meta(ge=0, le=20)] = 2  # extra pings per ID at connect before calling it missing

    def __post_init__(self) -> None:
        if not self.joints:
            raise ConfigError(f"bus on {self.port}: 'joints' is empty; list at least one joint")
        ids = [j.dxl_id for j in self.joints]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ConfigError(
                f"bus on {self.port}: Dynamixel IDs {dup} are used by more than one "
                "joint; every joint needs its own ID (change it with `igbt scan` "
                "to see what is on the bus)"
            )
        names = [j.name for j in self.joints]
        dupn = sorted({n for n in names if names.count(n) > 1})
        if dupn:
            raise ConfigError(f"bus on {self.port}: joint names {dupn} are repeated; names must be unique")
        for j in self.joints:
            if not 0 <= j.dxl_id <= 252:
                raise ConfigError(f"joint {j.name!r}: dxl_id={j.dxl_id} is outside 0..252")
            if j.sign not in (1, -1):
                raise ConfigError(f"joint {j.name!r}: sign={j.sign}; use +1 or -1")
            if not 1 <= j.servos <= 4:
                raise ConfigError(
                    f"joint {j.name!r}: servos={j.servos}; use 1, or 2 for a joint with a shadow servo (up to 4)"
                )
            for reg, value in j.position_gains().items():
                if not 0 <= value <= 16383:
                    raise ConfigError(
                        f"joint {j.name!r}: {reg}={value} is outside 0..16383 (raw "
                        "register units, e-Manual Position PID Gain)"
                    )
            if not (math.isfinite(j.min_rad) and math.isfinite(j.max_rad) and math.isfinite(j.offset_rad)):
                raise ConfigError(
                    f"joint {j.name!r}: min_rad={j.min_rad}, max_rad={j.max_rad}, offset_rad="
                    f"{j.offset_rad} must be finite (radians, within -2pi..2pi)"
                )
            if not j.min_rad < j.max_rad:
                raise ConfigError(f"joint {j.name!r}: min_rad={j.min_rad} must be below max_rad={j.max_rad}")
        if self.watchdog_ms is not None and not 20 <= self.watchdog_ms <= 127 * 20:
            raise ConfigError(
                f"bus on {self.port}: watchdog_ms={self.watchdog_ms}; the Bus Watchdog "
                "takes 20..2540 ms (units of 20 ms), or leave it unset to disable"
            )
        if self.baud_rate_bps not in BAUD_RATES.values():
            raise ConfigError(
                f"bus on {self.port}: baud_rate_bps={self.baud_rate_bps} is not a Dynamixel "
                f"baud rate; use one of {', '.join(str(b) for b in BAUD_RATES.values())}"
            )
        b = self.error_budget
        if b.retries_per_tick < 0 or b.max_errors_in_window < 0 or not 0 < b.window_s <= 60.0:
            raise ConfigError(f"bus on {self.port}: error_budget {b} must be non-negative with 0 < window_s <= 60")
