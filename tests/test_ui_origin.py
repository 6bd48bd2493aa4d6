"""The UI's server refuses other web pages (issue 13), as the attack was found: against a real `igbt ui`.

- cross-site websocket hijacking: a websocket with a foreign ``Origin`` gets 403, a same-origin one opens;
- DNS rebinding: ``Host: evil.example`` gets 403 (HTTP and websocket), a name given with
  ``--allow-host`` is served;
- bad messages from the page: one ``[ui] refused a page message`` line each, no traceback, the UI lives on;
- ``igbt ui --port 70000`` / ``-1`` / a taken port: a one-line error within seconds, no traceback;
- SIGTERM ends a running UI.

One router and one `igbt ui` serve the whole module (a few seconds to start).
"""

from __future__ import annotations

import asyncio
import http.client
import inspect
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgspec
import pytest
import viser
import websockets
import zstandard
from rig_runner import free_tcp_port
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.typing import Subprotocol

pytestmark = pytest.mark.slow  # real processes or long simulations: not in make test-fast

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "xm430_pair.toml"
SUBPROTOCOL = Subprotocol(f"viser-v{viser.__version__}")


class Proc:
    """A subprocess whose merged output is collected line by line."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", *args],
            cwd=ROOT,
            text=True,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None  # stdout=PIPE
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(text in line for line in self.lines):
                return True
            if self.proc.poll() is not None:
                self._reader.join(2.0)
                return any(text in line for line in self.lines)
            time.sleep(0.05)
        return False

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


@pytest.fixture(scope="module")
def ui():
    zport, port = free_tcp_port(), free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    router = Proc("router", "--listen", endpoint)
    page = None
    try:
        assert router.wait_line("listening", 30), router.output
        page = Proc(
            "ui",
            "--config",
            str(CONFIG),
            "--port",
            str(port),
            "--nice",
            "0",
            "--connect",
            endpoint,
            "--allow-host",
            "lab.example",
        )
        assert page.wait_line("[ui] serving", 60), page.output
        page.port = port
        yield page
    finally:
        if page is not None:
            page.stop()
        router.stop()


async def _handshake(port: int, host: str | None = None, origin: str | None = None):
    """Open a websocket with these headers; (status, body) of a refusal, or (101, first frame)."""
    headers = {"Origin": origin} if origin is not None else {}
    # The URI gives the Host header; the TCP connection goes to 127.0.0.1 whatever it names.
    try:
        async with connect(
            f"ws://{host or f'127.0.0.1:{port}'}",
            host="127.0.0.1",
            port=port,
            additional_headers=headers,
            subprotocols=[SUBPROTOCOL],
            open_timeout=20,
        ) as ws:
            frame = await asyncio.wait_for(ws.recv(), 20)
            return 101, frame
    except InvalidStatus as exc:
        return exc.response.status_code, bytes(exc.response.body).decode()


def _get(port: int, host: str) -> tuple[int, str]:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=20)
    try:
        conn.putrequest("GET", "/", skip_host=True)
        conn.putheader("Host", host)
        conn.endheaders()
        resp = conn.getresponse()
        return resp.status, resp.read().decode(errors="replace")
    finally:
        conn.close()


def test_a_websocket_from_a_foreign_page_is_refused_and_a_same_origin_one_accepted(ui):
    # The attack: a page on evil.example opens ws://127.0.0.1:PORT from the operator's browser.
    for _ in range(3):
        status, body = asyncio.run(_handshake(ui.port, origin="http://evil.example"))
        assert status == 403, body
        assert body.count("\n") == 1 and "evil.example" in body and "cross-site" in body
    status, body = asyncio.run(_handshake(ui.port, origin="https://127.0.0.1.evil.example"))
    assert status == 403, body
    # The page's own websocket (what the browser sends after loading http://127.0.0.1:PORT).
    status, frame = asyncio.run(_handshake(ui.port, origin=f"http://127.0.0.1:{ui.port}"))
    assert status == 101 and isinstance(frame, bytes) and len(frame) > 16
    status, _ = asyncio.run(_handshake(ui.port, host=f"localhost:{ui.port}", origin=f"http://localhost:{ui.port}"))
    assert status == 101
    # Logged once per origin, not per request.
    assert ui.wait_line("refused a websocket", 5)
    logged = [line for line in ui.lines if "refused a websocket" in line and "'http://evil.example'" in line]
    assert len(logged) == 1, ui.output


def test_a_request_naming_another_host_is_refused(ui):
    # The attack: evil.example re-pointed to 127.0.0.1 (DNS rebinding); the browser sends its name.
    status, body = _get(ui.port, f"evil.example:{ui.port}")
    assert status == 403 and "evil.example" in body and "--allow-host" in body
    status, body = asyncio.run(
        _handshake(ui.port, host=f"evil.example:{ui.port}", origin=f"http://evil.example:{ui.port}")
    )
    assert status == 403, body
    # Known names are served; --allow-host adds one.
    for host in (f"127.0.0.1:{ui.port}", f"localhost:{ui.port}", "lab.example:9000"):
        status, body = _get(ui.port, host)
        assert status == 200 and "<html" in body.lower(), (host, status)


def _find_uuid(frame: bytes, label: str) -> str | None:
    size = int.from_bytes(frame[:8], "little")
    csize = int.from_bytes(frame[8:16], "little")
    inner = msgspec.msgpack.decode(
        zstandard.ZstdDecompressor().decompress(frame[16 : 16 + csize], max_output_size=size)
    )
    for m in inner["messages"]:
        props = m.get("props") if isinstance(m.get("props"), dict) else m
        if isinstance(props, dict) and props.get("label") == label and "uuid" in m:
            return m["uuid"]
    return None


async def _send_bad_messages(port: int) -> None:
    origin = f"http://127.0.0.1:{port}"
    async with connect(
        f"ws://127.0.0.1:{port}",
        additional_headers={"Origin": origin},
        subprotocols=[SUBPROTOCOL],
        open_timeout=20,
        max_size=None,
    ) as ws:
        uuids: dict[str, str] = {}
        deadline = time.monotonic() + 20
        while len(uuids) < 2 and time.monotonic() < deadline:
            frame = await asyncio.wait_for(ws.recv(), 20)
            assert isinstance(frame, bytes), "viser sends binary frames"
            for label in ("Mode", "alpha joint1"):
                if label not in uuids and (u := _find_uuid(frame, label)) is not None:
                    uuids[label] = u
        assert len(uuids) == 2, f"the page's Mode dropdown and alpha slider were not in the first frames: {uuids}"

        def update(uuid: str, **updates) -> bytes:
            return msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": updates})

        # viser counts a client as connected once it reports its camera (as the page does at once).
        await ws.send(
            msgspec.msgpack.encode(
                {
                    "type": "ViewerCameraMessage",
                    "wxyz": [1.0, 0.0, 0.0, 0.0],
                    "position": [1.0, 1.0, 1.0],
                    "fov": 1.0,
                    "near": 0.01,
                    "far": 100.0,
                    "image_height": 480,
                    "image_width": 640,
                    "look_at": [0.0, 0.0, 0.0],
                    "up_direction": [0.0, 0.0, 1.0],
                }
            )
        )
        await asyncio.sleep(0.5)

        # One at a time: viser's callbacks read the widget's value when they run, not the message's.
        for bad in (
            update(uuids["Mode"], value="BOGUS"),  # not an option
            update(uuids["alpha joint1"], value=float("nan")),  # not finite
            update(uuids["alpha joint1"], value=1e9),  # out of range
            update(uuids["Mode"], nosuchprop=1),
        ):  # viser asserts
            await ws.send(bad)
            await asyncio.sleep(0.5)
        await ws.send(b"\x00garbage that is no msgpack")  # undecodable: dropped
        try:
            await asyncio.wait_for(ws.recv(), 10)
            await asyncio.wait_for(ws.recv(), 10)
        except (ConnectionClosed, TimeoutError):
            pass


def test_bad_messages_from_the_page_are_refused_with_one_line_each_and_no_traceback(ui):
    asyncio.run(_send_bad_messages(ui.port))
    assert ui.wait_line("(websocket)", 15), ui.output
    refused = [line for line in ui.lines if "[ui] refused a page message" in line]
    assert any("BOGUS" in line for line in refused), ui.output
    assert any("'alpha joint1' = nan" in line for line in refused), ui.output
    assert any("'alpha joint1' = 1000000000.0" in line for line in refused), ui.output
    assert any("(viser)" in line for line in refused), ui.output
    assert len(refused) >= 4, ui.output
    assert "Traceback" not in ui.output
    assert ui.proc.poll() is None
    # The page still connects after that.
    status, _ = asyncio.run(_handshake(ui.port, origin=f"http://127.0.0.1:{ui.port}"))
    assert status == 101


@pytest.mark.parametrize("after_s", [0.5, 2.0])
def test_sigterm_while_the_ui_starts_ends_it(after_s):
    """The hang as found: a stop signal during start-up (imports, Zenoh open, viser's start) was lost."""
    import socket

    silent = socket.socket()  # accepts TCP, never speaks Zenoh: the UI's Zenoh open waits on it
    silent.bind(("127.0.0.1", 0))
    silent.listen()
    p = Proc(
        "ui",
        "--config",
        str(CONFIG),
        "--port",
        str(free_tcp_port()),
        "--nice",
        "0",
        "--connect",
        f"tcp/127.0.0.1:{silent.getsockname()[1]}",
    )
    try:
        time.sleep(after_s)
        p.proc.send_signal(signal.SIGTERM)
        p.proc.wait(30)  # generous; it takes well under a second
        assert "Traceback" not in p.output, p.output
    finally:
        p.stop()
        silent.close()


def test_sigterm_ends_a_running_ui(ui):
    ui.proc.send_signal(signal.SIGTERM)
    ui.proc.wait(30)  # generous: a clean close takes about a second
    assert ui.wait_line("[ui] stopped", 5)
    assert "Traceback" not in ui.output


def _one_line_error(result: subprocess.CompletedProcess, *words: str) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.returncode != 0
    assert "Traceback" not in result.stderr + result.stdout
    assert len(lines) == 1, result.stderr
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("port", ["70000", "-1"])
def test_a_port_out_of_range_is_a_one_line_error_at_once(port):
    r = subprocess.run(
        [sys.executable, "-m", "server.cli", "ui", "--config", str(CONFIG), "--port", port],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    _one_line_error(r, "--port", port, "1..65535")


def test_a_taken_port_is_a_one_line_error_naming_it():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-m", "server.cli", "ui", "--config", str(CONFIG), "--port", str(port)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=30,
        )
    _one_line_error(r, f"port {port}", "taken", "--port")


def test_the_hook_point_in_viser_is_still_there():
    """Fails when a viser or websockets upgrade moves what server/ui/origin.py hooks."""
    from viser.infra import _infra

    from server.ui import origin

    src = inspect.getsource(_infra.WebsockServer._background_worker)
    assert "websockets.asyncio.server.serve(" in src and "process_request=" in src
    assert "process_request" in inspect.signature(websockets.asyncio.server.serve.__init__).parameters
    origin.install()
    assert origin.is_installed() and issubclass(websockets.asyncio.server.serve, origin._original_serve)
    # A server made by themed_server passed through the hook (themed_server refuses to serve otherwise).
    from server.ui.app import origin_guard, themed_server

    server = themed_server("127.0.0.1", free_tcp_port(), "hook check")
    try:
        assert origin_guard(server).hooked == 1
    finally:
        server.stop()


def test_the_rule_on_headers(caplog):
    from websockets.datastructures import Headers

    from server.ui.origin import MAX_LOGGED_ORIGINS, OriginGuard

    g = OriginGuard("127.0.0.1", ("lab.example",))
    ok = [
        {"Host": "127.0.0.1:8080", "Origin": "http://127.0.0.1:8080"},
        {"Host": "[::1]:8080"},
        {"Host": "localhost", "Origin": "http://localhost:80"},
        {"Host": "LAB.example.:9000"},
        {"Host": "localhost:9000", "Origin": "http://localhost:9000"},
    ]
    bad = [
        {"Host": "evil.example:8080"},
        {"Host": "127.0.0.1:8080", "Origin": "http://evil.example"},
        {"Host": "127.0.0.1:8080", "Origin": "null"},
        {"Host": "127.0.0.1:8080", "Origin": "http://127.0.0.1:9999"},
        {"Host": "192.0.2.1:8080"},
        {},
        {"Host": "127.0.0.1:8080", "Origin": "file://"},
    ]
    assert [g.check(Headers(h)) for h in ok] == [None] * len(ok)
    assert all(g.check(Headers(h)) is not None for h in bad)
    two_hosts = Headers([("Host", "127.0.0.1"), ("Host", "evil.example")])
    assert g.check(two_hosts) is not None
    # Bound to every interface: IP literals pass, names still need to be known.
    anywhere = OriginGuard("0.0.0.0")
    assert anywhere.check(Headers({"Host": "192.0.2.1:8080", "Origin": "http://192.0.2.1:8080"})) is None
    assert anywhere.check(Headers({"Host": "evil.example:8080"})) is not None

    # Logged once per origin, and bounded however many origins an attacker uses.
    class Conn:
        def respond(self, status, text):
            return status, text

    class Req:
        def __init__(self, headers):
            self.headers = Headers(headers)

    caplog.clear()
    for i in range(MAX_LOGGED_ORIGINS + 50):
        for _ in range(3):
            assert g.process_request(Conn(), Req({"Host": "127.0.0.1", "Origin": f"http://e{i}.evil"}))[0] == 403
    logs = [r.getMessage() for r in caplog.records if r.name == "server.ui.origin"]
    assert len(logs) == MAX_LOGGED_ORIGINS + 1 and sum(g.refused.values()) == 3 * (MAX_LOGGED_ORIGINS + 50)
