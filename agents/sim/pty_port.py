"""The emulator's end of a virtual serial port: a pty pair in raw mode.

The client (dynamixel-sdk through pyserial) opens the slave path like any
``/dev/ttyUSB*``; the emulator reads and writes the master. The emulator keeps
its own slave fd open so the master never sees EIO when the client closes and
reopens the port, and reads the client's baud rate from the slave's termios
(the speed pyserial set with tcsetattr), so a client at the wrong baud can be
ignored as a real bus would ignore it.
"""

from __future__ import annotations

import array
import fcntl
import os
import select
import termios
import tty

_SPEEDS: dict[int, int] = {}
for _bps in (
    9600,
    19200,
    38400,
    57600,
    115200,
    230400,
    460800,
    500000,
    576000,
    921600,
    1000000,
    1152000,
    1500000,
    2000000,
    2500000,
    3000000,
    3500000,
    4000000,
):
    _const = getattr(termios, f"B{_bps}", None)
    if _const is not None:
        _SPEEDS[_const] = _bps


_BOTHER = 0o010000
_TCGETS2 = 0x802C542A  # Linux: struct termios2 with the arbitrary speeds pyserial sets via BOTHER


def _custom_speed(fd: int) -> int | None:
    """The speed of a port set to a non-standard rate (pyserial's BOTHER path), or None."""
    buf = array.array("I", [0] * 11)  # 4 flags, c_line + 19 c_cc (= 5 words), ispeed, ospeed
    try:
        fcntl.ioctl(fd, _TCGETS2, buf, True)
    except OSError:
        return None
    if buf[2] & termios.CBAUD != _BOTHER:
        return None
    return int(buf[10]) or None


class PtyPort:
    """A raw pty pair; ``path`` is what clients open."""

    def __init__(self) -> None:
        self.master_fd, self.slave_fd = os.openpty()
        tty.setraw(self.master_fd)
        tty.setraw(self.slave_fd)
        os.set_blocking(self.master_fd, False)
        self.path = os.ttyname(self.slave_fd)
        self._closed = False

    def client_baud_bps(self) -> int | None:
        """The baud rate the client configured on the slave, or None if not a standard rate."""
        try:
            attrs = termios.tcgetattr(self.slave_fd)
        except termios.error:
            return None
        speed = _SPEEDS.get(attrs[5])
        if speed is None and attrs[5] == _BOTHER:
            speed = _custom_speed(self.slave_fd)
        return speed

    def read(self, max_bytes: int = 65536) -> bytes:
        try:
            return os.read(self.master_fd, max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return b""

    def write(self, data: bytes) -> None:
        """Write all of ``data`` (waits while the pty buffer is full)."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.master_fd, view)
                view = view[n:]
            except BlockingIOError:
                select.select([], [self.master_fd], [], 0.05)
            except OSError:
                return

    def discard_output(self) -> None:
        """Drop what the client has not read yet (used when the bus is unplugged)."""
        try:
            termios.tcflush(self.slave_fd, termios.TCIFLUSH)
        except termios.error:
            pass

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for fd in (self.master_fd, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass
