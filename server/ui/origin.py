"""Only same-origin websockets and known ``Host`` headers reach the UI's server (issue 13).

The page has no authentication, so without these checks any web page open in the operator's
browser could open a websocket to http://127.0.0.1:8080 and press STOP / Release, turn torque
off or switch modes (cross-site websocket hijacking: browsers let any page open a websocket
anywhere and only say where it came from in ``Origin``), and a page on a name the attacker
re-points to 127.0.0.1 could do the same as a "same-origin" page (DNS rebinding: the browser
then sends ``Host: evil.example``).

The rule, for every HTTP request and websocket handshake the viser server sees:

- ``Host`` (exactly one) must name this UI: ``localhost``, ``127.0.0.1``, ``[::1]``, this
  machine's host name, the address the UI is bound to, any name given with
  ``igbt ui --allow-host NAME``; when bound to every interface (``0.0.0.0`` / ``::``) also any
  IP address (an IP literal cannot be re-pointed, so it is no rebinding vector). The port in
  ``Host`` is not checked (an SSH tunnel may use another local port).
- ``Origin``, when the request carries one (browsers always send it on websockets), must be
  ``http(s)://`` + that same ``Host``: the page that opens the websocket was served by this UI.
  ``Origin: null`` (sandboxed frames, file:// pages) is refused. A request without ``Origin``
  is not from a web page (a script on this machine, which could talk to Zenoh anyway).

A refusal is HTTP 403 with a one-line reason; it is counted per origin (or host) and logged
once per origin, not per request (:attr:`OriginGuard.refused`).

How it is hooked: viser (1.1) builds its ``websockets`` server inside a private thread method
and passes its own ``process_request`` (the static file server); it offers no hook. So
:func:`install` replaces ONE attribute, ``websockets.asyncio.server.serve``, with a subclass
that chains :meth:`OriginGuard.process_request` in front of the ``process_request`` it is given,
but only while :func:`guarded` is constructing a viser server (``_pending``). :func:`guarded`
fails closed: if the server came up without passing through the hook (a viser upgrade
changed how it serves), it is stopped and the UI refuses to start.
tests/test_ui_origin.py checks the hook point and the refusals against a real ``igbt ui``.
"""

from __future__ import annotations

import http
import ipaddress
import logging
import socket
import threading
from collections import Counter
from collections.abc import Callable, Iterable
from contextlib import contextmanager
from urllib.parse import urlsplit

import websockets.asyncio.server

from agents.errors import IgbtError

logger = logging.getLogger(__name__)

LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
WILDCARD_ADDRESSES = ("", "0.0.0.0", "::")
DEFAULT_PORTS = {"http": 80, "https": 443}
MAX_LOGGED_ORIGINS = 100
"""Past this many distinct refused origins, a new one is only counted (not logged)."""


def split_host(value: str) -> tuple[str, int | None]:
    """``"[::1]:8080"`` -> ``("::1", 8080)``; names lower-case, without a trailing dot; port None if absent.

    Raises ValueError for what is no ``host[:port]``.
    """
    value = value.strip()
    if value.startswith("["):
        end = value.find("]")
        if end < 0:
            raise ValueError("unclosed [")
        name, rest = value[1:end], value[end + 1 :]
        if rest and not rest.startswith(":"):
            raise ValueError("junk after ]")
        port_text = rest[1:] if rest else None
    else:
        name, colon, port_text = value.partition(":")
        if ":" in port_text:
            raise ValueError("an IPv6 address in Host must be in brackets")
        port_text = port_text if colon else None
    if port_text is not None and not (port_text.isdigit() and 0 < int(port_text) < 65536):
        raise ValueError(f"bad port {port_text!r}")
    name = name.lower().rstrip(".")
    if not name:
        raise ValueError("empty host")
    return name, int(port_text) if port_text is not None else None


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name.split("%", 1)[0])
    except ValueError:
        return False
    return True


def machine_names() -> set[str]:
    """This machine's host name (and its first label, when the name has dots)."""
    name = socket.gethostname().lower().rstrip(".")
    return {name, name.split(".", 1)[0]} if name else set()


class OriginGuard:
    """The check for one server bound to ``bind_host``; ``extra_hosts`` from ``--allow-host``."""

    def __init__(self, bind_host: str, extra_hosts: Iterable[str] = ()):
        self.bind_host = bind_host.strip("[]").lower()
        self.any_ip = self.bind_host in WILDCARD_ADDRESSES
        names = set(LOOPBACK_NAMES) | machine_names() | {h.strip("[]").lower().rstrip(".") for h in extra_hosts}
        if not self.any_ip:
            names.add(self.bind_host)
        self.names = frozenset(n for n in names if n)
        self.refused: Counter[str] = Counter()
        """Refused requests per origin (or per Host when there was no Origin)."""
        self.accepted = 0
        self.hooked = 0
        """How many ``websockets`` servers this guard was put in front of (0: not protecting anything)."""
        self._lock = threading.Lock()

    def host_allowed(self, name: str) -> bool:
        return name in self.names or (self.any_ip and _is_ip(name))

    def check(self, headers) -> tuple[str, str] | None:
        """``(who, reason)`` when the request must be refused, None when it may pass."""
        hosts = headers.get_all("Host")
        if len(hosts) != 1:
            return (
                "(no Host)" if not hosts else "(several Host headers)",
                f"a request needs exactly one Host header (got {len(hosts)})",
            )
        host = hosts[0]
        try:
            name, port = split_host(host)
        except ValueError as exc:
            return host, f"Host {host!r} is not host[:port] ({exc})"
        origins = headers.get_all("Origin")
        who = origins[0] if origins else f"Host {host}"
        if not self.host_allowed(name):
            return who, (
                f"Host {host!r} is not a name of this UI (allowed: {', '.join(sorted(self.names))}"
                f"{', any IP address' if self.any_ip else ''}); to use that name, start it with "
                f"--allow-host {name}"
            )
        if not origins:
            return None
        if len(origins) > 1:
            return who, "several Origin headers"
        origin = origins[0]
        parts = urlsplit(origin)
        try:
            o_name, o_port = split_host(parts.netloc) if parts.netloc else ("", None)
        except ValueError:
            o_name, o_port = "", None
        scheme = parts.scheme.lower()
        if scheme not in DEFAULT_PORTS or not o_name:
            return who, f"cross-site request from origin {origin!r}: only pages served by this UI may connect"
        want_port = port if port is not None else DEFAULT_PORTS[scheme]
        got_port = o_port if o_port is not None else DEFAULT_PORTS[scheme]
        if (o_name, got_port) != (name, want_port):
            return who, (
                f"cross-site request from origin {origin!r}: only pages served by this UI (http://{host}) may connect"
            )
        return None

    def process_request(self, connection, request):
        """A ``websockets`` ``process_request``: None lets the request pass, a Response refuses it."""
        verdict = self.check(request.headers)
        if verdict is None:
            with self._lock:
                self.accepted += 1
            return None
        who, reason = verdict
        with self._lock:
            self.refused[who] += 1
            first = self.refused[who] == 1
            origins = len(self.refused)
        if first and origins > MAX_LOGGED_ORIGINS:
            # Many origins (an attacker's subdomains): one more line, then only the count.
            if origins == MAX_LOGGED_ORIGINS + 1:
                logger.warning(
                    "refused requests from more than %d origins; further new origins are only counted",
                    MAX_LOGGED_ORIGINS,
                )
            first = False
        if first:
            kind = "websocket" if request.headers.get_all("Upgrade") else "HTTP request"
            article = "a" if kind == "websocket" else "an"
            logger.warning(
                "refused %s %s (403): %s; further refusals for %s are only counted", article, kind, reason, who
            )
        return connection.respond(http.HTTPStatus.FORBIDDEN, f"igbt ui: refused: {reason}\n")


# -- the hook ------------------------------------------------------------------------------------
_hook_lock = threading.Lock()
_pending: OriginGuard | None = None
"""The guard of the viser server being constructed under :func:`guarded` (None otherwise)."""
_original_serve = websockets.asyncio.server.serve


class _GuardedServe(_original_serve):
    """``websockets.asyncio.server.serve`` that puts the pending guard in front of ``process_request``."""

    def __init__(self, *args, process_request=None, **kwargs):
        guard = _pending
        if guard is not None:
            inner = process_request

            def process_request(connection, request, _guard=guard, _inner=inner):
                refusal = _guard.process_request(connection, request)
                if refusal is not None or _inner is None:
                    return refusal
                return _inner(connection, request)

            guard.hooked += 1
        super().__init__(*args, process_request=process_request, **kwargs)


def install() -> None:
    """Put :class:`_GuardedServe` in place (idempotent). It acts only inside :func:`guarded`."""
    if websockets.asyncio.server.serve is not _GuardedServe:
        websockets.asyncio.server.serve = _GuardedServe  # type: ignore[misc]  # a deliberate patch of the class


def is_installed() -> bool:
    return websockets.asyncio.server.serve is _GuardedServe


@contextmanager
def guarded(guard: OriginGuard):
    """Construct a viser server inside this block: its websockets server gets ``guard``.

    viser starts its server thread in the constructor and waits until it serves, so the
    thread's call to ``serve`` falls inside the block; a lock keeps two constructions apart.
    """
    global _pending
    install()
    with _hook_lock:
        _pending = guard
        try:
            yield guard
        finally:
            _pending = None


def require_hooked(guard: OriginGuard, stop: Callable[[], None]) -> None:
    """Fail closed: a server that came up without the guard is stopped, and this says why."""
    if guard.hooked == 0:
        stop()
        raise IgbtError(
            "the UI's web server came up without its Origin/Host check (has viser changed how it "
            "serves? server/ui/origin.py hooks websockets.asyncio.server.serve); refusing to serve "
            "an unprotected page: pin viser to the version in pyproject.toml"
        )
