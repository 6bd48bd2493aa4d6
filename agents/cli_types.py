"""Argument types for every ``igbt`` command: a bad value is a one-line usage error, not a traceback.

Each function is an argparse ``type=``: it takes the text given on the command line and
returns the parsed value, or raises ``argparse.ArgumentTypeError`` with what is wrong and
what to give instead (argparse puts the flag's name in front). ``server/cli.py`` prints
such errors on one line. Used from ``agents/`` and ``server/`` alike, so it imports
nothing of either but the leaf module :mod:`agents.resources` (the shipped rigs).
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable
from pathlib import Path

ZENOH_HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
"""Zenoh link protocols whose address is HOST:PORT."""
ZENOH_PATH_PROTOCOLS = ("unixsock-stream", "unixpipe", "serial", "vsock")
"""Zenoh link protocols whose address is a path, a device or a vsock address."""

_HOST = re.compile(r"^(\[[0-9A-Fa-f:.%A-Za-z]+\]|[A-Za-z0-9_.\-]+|\*)$")


def _fail(text: str, message: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(f"{text!r}: {message}")


def _number(text: str, kind: Callable[[str], float | int], name: str):
    try:
        value = kind(text)
    except ValueError:
        raise _fail(text, f"not {name}") from None
    if isinstance(value, float) and not math.isfinite(value):
        raise _fail(text, f"not {name} (must be finite)")
    return value


def port(text: str) -> int:
    """A TCP/UDP port, 1..65535."""
    value = _number(text, int, "a port number")
    if not 1 <= value <= 65535:
        raise _fail(text, "a port is 1..65535")
    return value


def positive_int(text: str) -> int:
    value = _number(text, int, "a whole number")
    if value <= 0:
        raise _fail(text, "must be 1 or more")
    return value


def non_negative_int(text: str) -> int:
    value = _number(text, int, "a whole number")
    if value < 0:
        raise _fail(text, "must be 0 or more")
    return value


def positive_float(text: str) -> float:
    value = _number(text, float, "a number")
    if value <= 0:
        raise _fail(text, "must be above 0")
    return value


def non_negative_float(text: str) -> float:
    value = _number(text, float, "a number")
    if value < 0:
        raise _fail(text, "must be 0 or more")
    return value


def finite_float(text: str) -> float:
    return _number(text, float, "a number")


def int_range(low: int, high: int) -> Callable[[str], int]:
    """A whole number in ``low..high``."""

    def parse(text: str) -> int:
        value = _number(text, int, "a whole number")
        if not low <= value <= high:
            raise _fail(text, f"must be {low}..{high}")
        return value

    parse.__name__ = f"int_{low}_{high}"
    return parse


def float_range(low: float, high: float) -> Callable[[str], float]:
    """A number in ``[low, high]``."""

    def parse(text: str) -> float:
        value = _number(text, float, "a number")
        if not low <= value <= high:
            raise _fail(text, f"must be {low:g}..{high:g}")
        return value

    parse.__name__ = f"float_{low:g}_{high:g}"
    return parse


def existing_file(text: str) -> str:
    """A path to a file that exists (not a folder)."""
    path = Path(text).expanduser()
    if path.is_dir():
        raise _fail(text, "is a folder; give a file")
    if not path.is_file():
        raise _fail(text, "no such file")
    return text


def rig_config(text: str) -> str:
    """A rig config: a file, or the name of a shipped rig (``koch`` for the shipped
    ``configs/koch.toml``, found in a checkout and an installed wheel alike). Returns a path."""
    path = Path(text).expanduser()
    if path.is_file():
        return text
    if path.is_dir():
        raise _fail(text, "is a folder; give a rig config file or a shipped rig's name")
    from agents import resources

    if "/" not in text and not text.endswith(".toml") and text in resources.shipped_rigs():
        return str(resources.shipped_config(text))
    raise _fail(
        text,
        "no such file and no shipped rig of that name; shipped rigs: "
        + (", ".join(resources.shipped_rigs()) or "none"),
    )


def existing_folder(text: str) -> str:
    """A path to a folder that exists."""
    path = Path(text).expanduser()
    if path.is_file():
        raise _fail(text, "is a file; give a folder")
    if not path.is_dir():
        raise _fail(text, "no such folder")
    return text


def folder_path(text: str) -> str:
    """A folder that exists or can be made (no file, or file on the way, at that path)."""
    path = Path(text).expanduser()
    if path.exists() and not path.is_dir():
        raise _fail(text, "is a file; give a folder (an existing one or a new name)")
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise _fail(text, f"{str(parent)!r} is a file, so no folder can be made there")
    return text


def zenoh_listen_endpoint(text: str) -> str:
    """A Zenoh endpoint to listen on: as :func:`zenoh_endpoint`, and port 0 lets the system choose."""
    return zenoh_endpoint(text, lowest_port=0)


def zenoh_endpoint(text: str, lowest_port: int = 1) -> str:
    """A Zenoh endpoint: ``PROTOCOL/ADDRESS[?METADATA][#CONFIG]``, e.g. ``tcp/192.0.2.10:7447``.

    The shape only (the protocol is known, HOST:PORT with a port 1..65535 where the
    protocol takes one); whether anything answers there is Zenoh's business.
    """
    hint = "a Zenoh endpoint looks like tcp/HOST:PORT (or udp/, tls/, quic/), e.g. tcp/127.0.0.1:7447"
    proto, sep, rest = text.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not sep or not address:
        raise _fail(text, hint)
    if proto in ZENOH_PATH_PROTOCOLS:
        return text
    if proto not in ZENOH_HOST_PORT_PROTOCOLS:
        raise _fail(text, f"unknown protocol {proto!r}; {hint}")
    host, colon, port_text = address.rpartition(":")
    if not colon or not host or not _HOST.match(host):
        raise _fail(text, hint)
    if not port_text.isdigit() or not lowest_port <= int(port_text) <= 65535:
        raise _fail(text, f"port {port_text!r} is not {lowest_port}..65535; {hint}")
    return text


def host_name(text: str) -> str:
    """A host name or an IP address (for --allow-host and --host), without a port."""
    name = text.strip().lower().rstrip(".")
    if name.startswith("[") and name.endswith("]"):
        name = name[1:-1]
    if not name or not re.fullmatch(r"[a-z0-9_.\-:%]+", name):
        raise _fail(text, "not a host name or IP address (give e.g. lab-pc, lab-pc.example.org or 192.0.2.10)")
    return name
