"""Typed errors of the Dynamixel bus driver; each message says what to do next.

Every class derives from :class:`agents.errors.IgbtError` so the ``igbt`` command
line prints the message and exits 1 instead of a traceback.
"""

from __future__ import annotations

from collections.abc import Sequence

from agents.errors import IgbtError


class DynamixelError(IgbtError):
    """Base of everything the bus driver raises on purpose."""


class PortError(DynamixelError):
    """The serial port could not be opened or configured."""

    def __init__(self, message: str, port: str) -> None:
        super().__init__(message)
        self.port = port


class PortNotFoundError(PortError):
    """The device path does not exist (adapter unplugged, wrong name)."""


class PortPermissionError(PortError):
    """The device exists but this user may not open it (dialout group / udev)."""


class PortBusyError(PortError):
    """Another process holds the port (EBUSY or an exclusive lock)."""


class BaudRateError(DynamixelError):
    """Nothing answers at the configured baud rate, but motors answer at another one."""

    def __init__(self, message: str, port: str, baud_rate_bps: int, answering_bps: dict[int, list[int]]) -> None:
        super().__init__(message)
        self.port = port
        self.baud_rate_bps = baud_rate_bps
        self.answering_bps = answering_bps


class MotorMismatchError(DynamixelError):
    """Configured motors are missing, are another model, or have too old firmware."""

    def __init__(self, message: str, port: str, missing: Sequence[int], wrong: Sequence[int]) -> None:
        super().__init__(message)
        self.port = port
        self.missing = list(missing)
        self.wrong = list(wrong)


class BusCommunicationError(DynamixelError):
    """A transaction failed past the retry/error budget (timeouts, CRC errors, unplug)."""

    def __init__(self, message: str, port: str, ids: Sequence[int], result_text: str) -> None:
        super().__init__(message)
        self.port = port
        self.ids = list(ids)
        self.result_text = result_text


class ErrorBudgetExceeded(BusCommunicationError):
    """Too many transient errors inside the rolling window, even if retries succeeded."""


class MotorStatusError(DynamixelError):
    """A motor answered with an error in its status packet (range, access, ...)."""

    def __init__(self, message: str, port: str, dxl_id: int, error: int) -> None:
        super().__init__(message)
        self.port = port
        self.dxl_id = dxl_id
        self.error = error
