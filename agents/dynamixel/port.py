"""Open a Dynamixel serial port through dynamixel-sdk, with errors that say what to do.

The SDK's PortHandler opens the device with pyserial and turns every failure into
a bare ``False`` or a raw exception. Here the port is opened with an exclusive
lock (so two processes cannot talk over each other on one bus) and each failure
becomes a typed error: a missing device lists the serial devices that do exist,
a permission problem names the dialout group and a udev rule, a busy port says
another process holds it.
"""

from __future__ import annotations

import errno
import glob
import grp
import os
import pwd
import select
import stat
import time

import serial
from dynamixel_sdk import PortHandler

from agents.dynamixel.errors import PortBusyError, PortError, PortNotFoundError, PortPermissionError

#: The udev rule that gives everyone read/write on ROBOTIS U2D2 / FTDI adapters and sets
#: the FTDI latency timer to 1 ms (put it in /etc/udev/rules.d/99-dynamixel.rules).
UDEV_RULE = 'SUBSYSTEM=="tty", ATTRS{idVendor}=="0403", ATTRS{idProduct}=="6014", MODE="0666"'
LATENCY_UDEV_RULE = 'ACTION=="add", SUBSYSTEM=="usb-serial", DRIVER=="ftdi_sio", ATTR{latency_timer}="1"'


#: Extra answer window on a pseudo-terminal. Only the emulator serves ptys, and on a loaded
#: machine it can answer after the SDK's ~35 ms window; the late answer would then be taken
#: for the answer to the next request. Real adapters keep the SDK's window.
PTY_EXTRA_TIMEOUT_MS = 40.0


_PTY_MAJORS = range(136, 144)  # Unix98 pty slaves


def is_pty(path: str) -> bool:
    """True for a pseudo-terminal (what the emulator serves), by the device's major number."""
    try:
        st = os.stat(path)
    except OSError:
        return False
    return stat.S_ISCHR(st.st_mode) and os.major(st.st_rdev) in _PTY_MAJORS


class LockedPortHandler(PortHandler):
    """dynamixel-sdk PortHandler that opens the device with an exclusive lock (flock)."""

    extra_timeout_ms = 0.0
    rx_bytes = 0
    """Bytes received so far (read or discarded): tells a bus that answers, however badly, from a
    silent one."""

    def getCurrentTime(self):
        """Milliseconds on the monotonic clock. The SDK reads the wall clock, which NTP, a clock step
        or faketime moves: a step back would stretch a packet's timeout, a step forward cut it."""
        return time.monotonic_ns() / 1e6

    def setPacketTimeout(self, packet_length):
        super().setPacketTimeout(packet_length)
        self.packet_timeout += self.extra_timeout_ms

    def setPacketTimeoutMillis(self, msec):
        super().setPacketTimeoutMillis(msec + self.extra_timeout_ms)

    def setupPort(self, cflag_baud):
        if self.is_open:
            self.closePort()
        self.ser = serial.Serial(
            port=self.port_name, baudrate=self.baudrate, bytesize=serial.EIGHTBITS, timeout=0, exclusive=True
        )
        self.is_open = True
        self.ser.reset_input_buffer()
        self.tx_time_per_byte = (1000.0 / self.baudrate) * 10.0
        return True

    def readPort(self, length):
        """Wait (in the kernel, not spinning) up to the packet's remaining timeout for bytes.

        The SDK polls readPort in a tight loop; blocking in select() until a byte
        arrives (capped at 2 ms so the SDK's own timeout logic still runs) frees the
        CPU and the GIL for whatever else runs, and returns as soon as data is there.
        """
        fd = self.ser.fd
        remaining_ms = self.packet_timeout - self.getTimeSinceStart() if self.packet_timeout else 0.0
        wait_s = min(max(remaining_ms, 0.0) / 1000.0, 0.002)
        ready, _, _ = select.select([fd], [], [], wait_s)
        if not ready:
            return b""
        data = os.read(fd, length)
        if not data:
            raise serial.SerialException(
                f"{self.port_name}: device reports readiness to read but returned no data (device disconnected?)"
            )
        self.rx_bytes += len(data)
        return data

    def writePort(self, packet):
        """The packet in one ``os.write`` (pyserial's write adds a conversion and a select per call);
        a partial write or a full buffer is waited out in select."""
        data = bytes(packet)
        fd = self.ser.fd
        written = 0
        while written < len(data):
            try:
                written += os.write(fd, data[written:])
            except BlockingIOError:
                select.select([], [fd], [], 0.01)
        return written

    def discard_input(self) -> int:
        """Read and throw away whatever has arrived (late answers); the number of bytes."""
        n = 0
        fd = self.ser.fd
        while select.select([fd], [], [], 0)[0]:
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                break
            if not data:
                break
            n += len(data)
        self.rx_bytes += n
        return n

    def closePort(self):
        if self.ser is not None:
            self.ser.close()
        self.is_open = False


def present_serial_devices() -> list[str]:
    """Serial devices a Dynamixel adapter could be: ttyUSB*, ttyACM*, /dev/serial/by-id/*."""
    found: list[str] = []
    for pattern in ("/dev/ttyUSB*", "/dev/ttyACM*", "/dev/serial/by-id/*"):
        found += sorted(glob.glob(pattern))
    return found


def _user_name() -> str:
    try:
        return pwd.getpwuid(os.geteuid()).pw_name
    except KeyError:
        return str(os.geteuid())


def device_group(path: str) -> str | None:
    """Name of the group that owns ``path`` (usually dialout), or None."""
    try:
        gid = os.stat(path).st_gid
        return grp.getgrgid(gid).gr_name
    except (OSError, KeyError):
        return None


def permission_fix(path: str) -> str:
    """What to run so this user may open ``path``."""
    group = device_group(path) or "dialout"
    return (
        f"add your user to the {group!r} group: `sudo usermod -aG {group} {_user_name()}` and "
        f"log out and in again (check with `groups`), or install a udev rule such as "
        f"`{UDEV_RULE}` in /etc/udev/rules.d/99-dynamixel.rules and run "
        "`sudo udevadm control --reload && sudo udevadm trigger`"
    )


def missing_device_message(path: str) -> str:
    """The message for a device path that does not exist, listing the ones that do."""
    present = present_serial_devices()
    listed = ", ".join(present) if present else "none (no ttyUSB*, ttyACM* or /dev/serial/by-id/*)"
    return (
        f"serial port {path} does not exist. Serial devices present: {listed}. "
        "Plug in the U2D2/USB adapter and power the motors, or set the right port in the "
        "config (prefer a stable /dev/serial/by-id/... path); `dmesg | tail` shows what the "
        "kernel named the adapter"
    )


def busy_message(path: str, detail: str) -> str:
    return (
        f"serial port {path} is in use by another process ({detail}). Stop the other program "
        f"(find it with `fuser -v {path}` or `lsof {path}`; a Dynamixel Wizard, another igbt "
        "agent or a forgotten `igbt emulate`/`igbt scan`), then retry"
    )


def check_access(path: str) -> None:
    """Raise the typed error for a missing or unreadable device without opening it."""
    if not os.path.exists(path):
        raise PortNotFoundError(missing_device_message(path), path)
    if not os.access(path, os.R_OK | os.W_OK):
        raise PortPermissionError(f"permission denied on serial port {path}: {permission_fix(path)}", path)


def open_port(path: str, baud_rate_bps: int) -> LockedPortHandler:
    """Open ``path`` at ``baud_rate_bps`` with an exclusive lock; typed errors on failure."""
    check_access(path)
    port = LockedPortHandler(path)
    if is_pty(path):
        port.extra_timeout_ms = PTY_EXTRA_TIMEOUT_MS
    if port.getCFlagBaud(baud_rate_bps) <= 0:
        raise PortError(
            f"baud rate {baud_rate_bps} bps is not supported by dynamixel-sdk's port "
            f"handler on {path}; use one of 57600, 115200, 1000000, 2000000, 3000000, "
            "4000000 (and set the motors' Baud Rate register to match)",
            path,
        )
    port.baudrate = baud_rate_bps
    try:
        port.openPort()
    except serial.SerialException as exc:
        code = exc.errno if isinstance(exc.errno, int) else None
        text = str(exc)
        if code in (errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK) or "exclusively lock" in text:
            raise PortBusyError(busy_message(path, text), path) from exc
        if code in (errno.EACCES, errno.EPERM):
            raise PortPermissionError(f"permission denied on serial port {path}: {permission_fix(path)}", path) from exc
        if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
            raise PortNotFoundError(missing_device_message(path), path) from exc
        if code == errno.ENOTTY or "Inappropriate ioctl" in text:
            present = ", ".join(present_serial_devices()) or "none"
            raise PortError(
                f"{path} is not a serial port (not a tty). Serial devices present: "
                f"{present}; set the adapter's path as the port",
                path,
            ) from exc
        raise PortError(
            f"could not open serial port {path}: {text}. Check the adapter is plugged in and no other program uses it",
            path,
        ) from exc
    except OSError as exc:  # termios on something that is not a tty
        raise PortError(
            f"could not configure {path} as a serial port at {baud_rate_bps} bps: {exc}. "
            "Is it really the adapter's tty?",
            path,
        ) from exc
    return port
