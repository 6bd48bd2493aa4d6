"""Opening Zenoh sessions the same way in every process.

By default every process of a rig is a Zenoh *client* of one router
(``igbt router``, started by ``igbt demo``) on ``tcp/127.0.0.1:7447``: the router
routes between machines and lets any process stop or restart without cutting
the others off. Peer mode (``mode = "peer"``) suits processes that can all
reach each other directly.

A session is configured from the rig's ``[zenoh]`` table, then from an optional
Zenoh config file, then from ``KEY:VALUE`` overrides given on the command line
(JSON5 values, as in the zenoh-python examples), then from ``--connect`` /
``--listen`` endpoints. Multicast scouting is off unless asked for, so a lab
network sees nothing it was not pointed at.

Security (docs/security.md): relative file paths inside a Zenoh config file (TLS
certificates and keys, the user/password dictionary) are resolved against that
file's directory, so ``configs/zenoh/*.json5`` work from any working directory.
Credentials for user/password authentication come only from the environment
(``IGBT_ZENOH_USER`` and ``IGBT_ZENOH_PASSWORD``, or ``IGBT_ZENOH_PASSWORD_FILE``
naming a file that holds the password), never from the command line, and are
never printed: error messages blank them out.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

import msgspec
import zenoh

from agents.errors import ConfigError, IgbtError

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
"""Where a client looks for its router when no endpoint is given."""
ENDPOINT_SHAPE = (
    "a Zenoh endpoint looks like tcp/HOST:PORT (or udp/, tls/, quic/), e.g. tcp/127.0.0.1:7447; "
    "fix --connect / --listen or the config's [zenoh] endpoints"
)


SampleLink = Literal["auto", "udp", "off"]
MAX_LINKS = 2
"""Links per transport each session admits: one reliable (TCP) and one best-effort (UDP)."""
SAMPLE_LINK_OPEN_TIMEOUT_MS = 3000
"""How long opening a link may take when a UDP link is asked for. Zenoh's default (10 s) is how
long a session would wait before it starts without a UDP link that a firewall blocks."""
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")


def _host_port(endpoint: str) -> tuple[str, str, str] | None:
    """``(proto, host, port)`` of ``proto/HOST:PORT[?...][#...]``, or None for other shapes."""
    proto, sep, rest = endpoint.partition("/")
    if not sep:
        return None
    address = rest.split("?", 1)[0].split("#", 1)[0]
    host, colon, port = address.rpartition(":")
    if not colon or not host or not port.isdigit():
        return None
    return proto, host, port


def udp_companion(endpoint: str, policy: SampleLink) -> str | None:
    """The ``udp/HOST:PORT`` link that carries samples beside ``endpoint``, or None.

    Only a plain ``tcp/`` endpoint gets one: a ``tls/`` or ``quic/`` endpoint is encrypted and a
    plain UDP link beside it would not be, and a unix socket is on one host. ``"auto"`` adds it
    only for a host other than loopback.
    """
    parts = _host_port(endpoint)
    if policy == "off" or parts is None or parts[0] != "tcp":
        return None
    if policy == "auto" and parts[1] in LOOPBACK_HOSTS:
        return None
    return f"udp/{parts[1]}:{parts[2]}"


class ZenohConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The ``[zenoh]`` table of a rig config."""

    mode: Literal["peer", "client", "router"] = "client"
    connect: tuple[str, ...] = ()
    """Endpoints to connect to, e.g. ``"tcp/192.0.2.10:7447"``; a client without any uses
    :data:`DEFAULT_ROUTER`."""
    listen: tuple[str, ...] = ()
    """Endpoints to listen on, e.g. ``"tcp/127.0.0.1:7447"``."""
    config_file: str | None = None
    """A Zenoh JSON5 config file, applied before ``overrides``."""
    multicast_scouting: bool = False
    overrides: tuple[str, ...] = ()
    """``KEY:VALUE`` pairs, VALUE in JSON5, e.g. ``"transport/unicast/lowlatency:true"``."""
    sample_link: SampleLink = "auto"
    """How latest-value samples (states, commands) travel (agents/delivery.py): ``"udp"`` adds a
    ``udp/HOST:PORT`` link beside every ``tcp/HOST:PORT`` endpoint, so samples never wait behind a
    TCP retransmission while requests and status stay on TCP; ``"off"`` keeps TCP only; ``"auto"``
    (the default) is ``"udp"`` for endpoints on other machines and ``"off"`` on loopback."""


def merged(
    base: ZenohConfig,
    *,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    overrides: Sequence[str] = (),
    mode: str | None = None,
    config_file: str | None = None,
    sample_link: SampleLink | None = None,
) -> ZenohConfig:
    """``base`` with command-line additions (endpoints are added, not replaced)."""
    return msgspec.structs.replace(
        base,
        connect=tuple(base.connect) + tuple(connect),
        listen=tuple(base.listen) + tuple(listen),
        overrides=tuple(base.overrides) + tuple(overrides),
        mode=mode or base.mode,
        config_file=config_file or base.config_file,
        sample_link=sample_link or base.sample_link,
    )


PATH_KEYS = (
    "transport/link/tls/root_ca_certificate",
    "transport/link/tls/listen_certificate",
    "transport/link/tls/listen_private_key",
    "transport/link/tls/connect_certificate",
    "transport/link/tls/connect_private_key",
    "transport/auth/usrpwd/dictionary_file",
)
"""Config keys holding file paths; relative ones in a config file are taken from the file's directory."""

ENV_USER, ENV_PASSWORD, ENV_PASSWORD_FILE = "IGBT_ZENOH_USER", "IGBT_ZENOH_PASSWORD", "IGBT_ZENOH_PASSWORD_FILE"


def credentials(env: Mapping[str, str] | None = None) -> tuple[str, str] | None:
    """The user/password from the environment, or None when none is set."""
    env = os.environ if env is None else env
    user, password, pw_file = env.get(ENV_USER), env.get(ENV_PASSWORD), env.get(ENV_PASSWORD_FILE)
    if not (user or password or pw_file):
        return None
    if password is None and pw_file:
        try:
            password = Path(pw_file).read_text().strip("\r\n")
        except OSError as exc:
            raise ConfigError(
                f"{ENV_PASSWORD_FILE}={pw_file!r} could not be read ({exc.strerror}): "
                "point it at a readable file holding only the password"
            ) from None
    if not user or not password:
        raise ConfigError(
            f"Zenoh user/password authentication needs both {ENV_USER} and {ENV_PASSWORD} "
            f"(or {ENV_PASSWORD_FILE}); only {'the user' if user else 'the password'} is set"
        )
    return user, password


def _redact(text: str, secrets: Sequence[str]) -> str:
    for secret in secrets:
        if secret:
            text = text.replace(secret, "***")
    return text


def _resolve_paths(conf: zenoh.Config, base: Path) -> None:
    for k in PATH_KEYS:
        value = json.loads(conf.get_json(k))
        if isinstance(value, str) and value and not Path(value).is_absolute():
            conf.insert_json5(k, json.dumps(str(base / value)))


def _link_group(endpoint: str, policy: SampleLink) -> object:
    """A connect entry: ``endpoint`` alone, or it and its UDP companion as one group of links to
    the same router (Zenoh's ``allOf`` strategy: a client opens every link of the group)."""
    companion = udp_companion(endpoint, policy)
    return {"strategy": "allOf", "locators": [endpoint, companion]} if companion else endpoint


def build_config(cfg: ZenohConfig, env: Mapping[str, str] | None = None) -> zenoh.Config:
    try:
        conf = zenoh.Config.from_file(cfg.config_file) if cfg.config_file else zenoh.Config()
    except (zenoh.ZError, OSError) as exc:
        raise ConfigError(f"zenoh config file {cfg.config_file!r} could not be read: {exc}") from None
    if cfg.config_file:
        _resolve_paths(conf, Path(cfg.config_file).resolve().parent)
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    from_file = json.loads(conf.get_json("connect/endpoints")) if cfg.config_file else None
    connect = list(cfg.connect) or ([DEFAULT_ROUTER] if cfg.mode == "client" and not from_file else [])
    listen = list(cfg.listen)
    connect_value: list[object] = list(connect)
    companions = [c for c in (udp_companion(e, cfg.sample_link) for e in [*connect, *listen]) if c]
    if companions:
        conf.insert_json5("transport/unicast/max_links", json.dumps(MAX_LINKS))
        conf.insert_json5("transport/unicast/open_timeout", json.dumps(SAMPLE_LINK_OPEN_TIMEOUT_MS))
        listen += [c for e in cfg.listen if (c := udp_companion(e, cfg.sample_link)) and c not in listen]
        connect_value = [_link_group(e, cfg.sample_link) for e in connect]
    for key, endpoints in (("connect/endpoints", connect_value), ("listen/endpoints", listen)):
        if not endpoints:
            continue
        try:
            conf.insert_json5(key, json.dumps(endpoints))
        except zenoh.ZError:
            raise ConfigError(
                f"zenoh {key.split('/')[0]} endpoints {endpoints} are not valid: {ENDPOINT_SHAPE}"
            ) from None
    for item in cfg.overrides:
        k, sep, v = item.partition(":")
        if not sep or not k:
            raise ConfigError(f"zenoh override {item!r} is not KEY:VALUE (e.g. 'transport/unicast/lowlatency:true')")
        if k.strip("/").startswith("transport/auth/usrpwd/password"):
            raise ConfigError(
                "a Zenoh password on the command line would show in `ps` and shell history: "
                f"set {ENV_PASSWORD} or {ENV_PASSWORD_FILE} instead"
            )
        try:
            conf.insert_json5(k, v)
        except zenoh.ZError as exc:
            raise ConfigError(f"zenoh override {item!r} was refused: {exc}") from None
    creds = credentials(env)
    if creds is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(creds[0]))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(creds[1]))
    return conf


def open_session(cfg: ZenohConfig) -> zenoh.Session:
    """Open a session; a failure says which endpoint and what to check."""
    creds = credentials()
    conf = build_config(cfg)
    connect = json.loads(conf.get_json("connect/endpoints")) or list(cfg.connect)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        message = _redact(str(exc), [creds[1]] if creds else [])
        hint = ""
        if cfg.mode == "client":
            hint = (
                f" A client needs a Zenoh router at {connect}: start one with "
                "`igbt router` (igbt demo starts its own), or pass --connect tcp/HOST:PORT."
            )
        if cfg.config_file:
            hint += (
                f" With {cfg.config_file}: are the router and this process using certificates of the same "
                "CA, is this process's certificate/user allowed, and does the endpoint use tls/ with the "
                "host name in the router's certificate? (docs/security.md)"
            )
        if "Address already in use" in message:
            hint = (
                " Another process already listens there: stop it (is an `igbt demo` running?) "
                "or pick another port with --listen."
            )
        raise IgbtError(
            f"could not open a Zenoh session (mode {cfg.mode}, listen {list(cfg.listen)}, "
            f"connect {connect}): {message}.{hint}"
        ) from None
