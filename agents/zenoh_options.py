"""The Zenoh command-line flags of every ``igbt`` command, in one place.

Every command that opens a Zenoh session takes the same five flags, parsed into one
:class:`ZenohFlags` value and applied on top of the rig's ``[zenoh]`` table (or a
command's own base config) by :func:`session_config`:

- ``--connect ENDPOINT`` (repeatable): endpoints to connect to, added to the base's;
- ``--listen ENDPOINT`` (repeatable): endpoints to listen on, added to the base's;
- ``--zenoh-config FILE``: a Zenoh JSON5 config file (TLS, ACL: docs/security.md);
- ``-o KEY:VALUE`` / ``--zenoh-option`` (repeatable): a Zenoh config override, VALUE in JSON5;
- ``--sample-link auto|udp|off``: how states and commands travel (agents/delivery.py).

How a session is then built from a :class:`agents.zenoh_session.ZenohConfig` is
agents/zenoh_session.py's business.
"""

from __future__ import annotations

import argparse
from typing import get_args

import msgspec

from agents import cli_types
from agents.zenoh_session import SampleLink, ZenohConfig, merged


class ZenohFlags(msgspec.Struct, frozen=True, kw_only=True):
    """What the Zenoh flags of one command line said."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: str | None = None
    overrides: tuple[str, ...] = ()
    sample_link: SampleLink | None = None


def add_arguments(
    p: argparse.ArgumentParser,
    *,
    listen: bool = True,
    connect_help: str = "Zenoh endpoint to connect to, e.g. tcp/192.0.2.10:7447 (repeatable)",
    listen_help: str = "Zenoh endpoint to listen on (repeatable)",
    config_help: str = "a Zenoh JSON5 config file (TLS, access control: docs/security.md)",
) -> None:
    """Add ``--connect``, ``--listen`` (unless ``listen=False``), ``--zenoh-config`` and ``-o``."""
    p.add_argument(
        "--connect", action="append", default=[], metavar="ENDPOINT", type=cli_types.zenoh_endpoint, help=connect_help
    )
    if listen:
        p.add_argument(
            "--listen",
            action="append",
            default=[],
            metavar="ENDPOINT",
            type=cli_types.zenoh_listen_endpoint,
            help=listen_help,
        )
    p.add_argument("--zenoh-config", metavar="FILE", type=cli_types.existing_file, help=config_help)
    p.add_argument(
        "-o",
        "--zenoh-option",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        dest="zenoh_overrides",
        help="Zenoh config override, VALUE in JSON5 (repeatable)",
    )
    p.add_argument(
        "--sample-link",
        choices=get_args(SampleLink),
        help="how states and commands travel: udp = a best-effort UDP link beside each tcp/ endpoint, "
        "off = TCP only, auto = udp except on loopback (default: the rig's [zenoh] sample_link, auto)",
    )


def from_args(args: argparse.Namespace) -> ZenohFlags:
    """The :class:`ZenohFlags` of parsed arguments (flags a command does not take count as absent)."""
    return ZenohFlags(
        connect=tuple(getattr(args, "connect", None) or ()),
        listen=tuple(getattr(args, "listen", None) or ()),
        config_file=getattr(args, "zenoh_config", None),
        overrides=tuple(getattr(args, "zenoh_overrides", None) or ()),
        sample_link=getattr(args, "sample_link", None),
    )


def given(flags: ZenohFlags) -> bool:
    """True when any Zenoh flag was given."""
    return bool(flags.connect or flags.listen or flags.config_file or flags.overrides or flags.sample_link)


def session_config(base: ZenohConfig, flags: ZenohFlags, *, mode: str | None = None) -> ZenohConfig:
    """``base`` (the rig's ``[zenoh]``) with the command line's additions; endpoints are added."""
    return merged(
        base,
        connect=flags.connect,
        listen=flags.listen,
        overrides=flags.overrides,
        config_file=flags.config_file,
        mode=mode,
        sample_link=flags.sample_link,
    )
