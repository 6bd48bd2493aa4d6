"""Samples travel best-effort on a UDP link beside the TCP one; requests stay on TCP (issue 16).

The unit tests check how agents/zenoh_session.py expands endpoints. The namespace test runs a
real ``igbt router`` and two real client sessions on two "machines" (network namespaces joined by
a veth link) and blocks one protocol at a time with iptables: with TCP blocked, samples keep
arriving and requests wait (then all arrive); with UDP blocked, samples stop and requests go on.
So a lost TCP segment never holds a sample back, and a lost datagram costs only samples.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from pathlib import Path

import pytest

from agents import zenoh_options
from agents.zenoh_session import MAX_LINKS, ZenohConfig, build_config, udp_companion
from server.netbench import netns

ROOT = Path(__file__).resolve().parents[1]
IGBT = str(ROOT / ".venv" / "bin" / "igbt")


# -- how endpoints are expanded -------------------------------------------------------------------
@pytest.mark.parametrize(
    ("endpoint", "policy", "companion"),
    [
        ("tcp/192.0.2.10:7447", "auto", "udp/192.0.2.10:7447"),
        ("tcp/192.0.2.10:7447", "off", None),
        ("tcp/127.0.0.1:7447", "auto", None),
        ("tcp/127.0.0.1:7447", "udp", "udp/127.0.0.1:7447"),
        ("tcp/[::1]:7447", "auto", None),
        ("tcp/lab-router.local:7500#iface=eth0", "auto", "udp/lab-router.local:7500"),
        ("tls/router.lab:7447", "udp", None),
        ("udp/192.0.2.10:7447", "auto", None),
        ("unixsock-stream//tmp/igbt.sock", "udp", None),
    ],
)
def test_which_endpoints_get_a_udp_companion(endpoint, policy, companion):
    assert udp_companion(endpoint, policy) == companion


def _json(conf, key):
    return json.loads(conf.get_json(key))


def test_a_client_connects_tcp_and_udp_as_one_group_with_two_links():
    conf = build_config(ZenohConfig(mode="client", connect=("tcp/192.0.2.10:7447",)))
    assert _json(conf, "connect/endpoints") == [
        {"strategy": "allOf", "locators": ["tcp/192.0.2.10:7447", "udp/192.0.2.10:7447"]}
    ]
    assert _json(conf, "transport/unicast/max_links") == MAX_LINKS == 2


def test_a_router_listens_on_udp_beside_tcp_and_loopback_stays_as_it_was():
    conf = build_config(ZenohConfig(mode="router", listen=("tcp/0.0.0.0:7447", "tcp/127.0.0.1:7448")))
    assert _json(conf, "listen/endpoints") == ["tcp/0.0.0.0:7447", "tcp/127.0.0.1:7448", "udp/0.0.0.0:7447"]
    local = build_config(ZenohConfig(mode="client", connect=("tcp/127.0.0.1:7447",)))
    assert _json(local, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    assert _json(local, "transport/unicast/max_links") == 1


def test_sample_link_off_keeps_tcp_only_and_the_flag_overrides_the_rig():
    import argparse

    p = argparse.ArgumentParser()
    zenoh_options.add_arguments(p)
    flags = zenoh_options.from_args(p.parse_args(["--sample-link", "off"]))
    cfg = zenoh_options.session_config(ZenohConfig(connect=("tcp/192.0.2.10:7447",)), flags)
    assert cfg.sample_link == "off"
    assert _json(build_config(cfg), "connect/endpoints") == ["tcp/192.0.2.10:7447"]
    with pytest.raises(SystemExit):
        p.parse_args(["--sample-link", "sometimes"])


# -- on a real link between two namespaces ----------------------------------------------------------
class _Lines:
    """JSON lines of a process's stdout, collected by a thread."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lines: list[dict] = []
        self.ready = threading.Event()
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()

    def _read(self, proc: subprocess.Popen) -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            if raw.startswith("{"):
                line = json.loads(raw)
                if line.get("ready"):
                    self.ready.set()
                else:
                    self.lines.append(line)
            elif "listening" in raw:
                self.ready.set()


def _between(lines: list[dict], t0: float, t1: float) -> list[dict]:
    return [w for w in lines if t0 <= w["t"] < t1]


@pytest.mark.system
def test_blocking_tcp_stalls_only_requests_and_blocking_udp_stops_only_samples():
    why = netns.unavailable()
    if why:
        pytest.skip(why)
    env = {**os.environ, "PYTHONPATH": f"{ROOT}:{ROOT / 'tests' / 'support'}"}
    py = str(ROOT / ".venv" / "bin" / "python")
    with netns.Topology(["hub", "arm"]) as topo:
        link = topo.link("hub", "arm")
        endpoint = f"tcp/{link.a_addr}:7447"
        procs = []
        try:
            router = subprocess.Popen(
                topo.exec_argv("hub", [IGBT, "router", "--listen", endpoint]),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                env=env,
            )
            procs.append(router)
            assert _Lines(router).ready.wait(20), "the router did not start"
            sub = subprocess.Popen(
                topo.exec_argv("hub", [py, "-m", "link_probe", "sub", "--connect", endpoint, "--seconds", "14"]),
                stdout=subprocess.PIPE,
                text=True,
                env=env,
            )
            procs.append(sub)
            got = _Lines(sub)
            assert got.ready.wait(20), "the subscriber did not start"
            pub = subprocess.Popen(
                topo.exec_argv("arm", [py, "-m", "link_probe", "pub", "--connect", endpoint, "--seconds", "13"]),
                env=env,
            )
            procs.append(pub)
            ipt = ["iptables"]

            def block(proto: str, on: bool) -> None:
                # Dropped on arrival at both ends, as a lossy network drops them: a DROP on OUTPUT
                # would fail the sender's sendto() instead, and Zenoh closes a link whose socket fails.
                verb = "-A" if on else "-D"
                for role, dev in (("arm", "to-hub"), ("hub", "to-arm")):
                    topo.run(role, [*ipt, verb, "INPUT", "-i", dev, "-p", proto, "-j", "DROP"])

            # wait until samples and requests flow, then time every phase from the subscriber's clock
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and not any(w["sample"] and w["request"] for w in got.lines):
                time.sleep(0.1)
            assert got.lines, "nothing arrived at all"
            time.sleep(1.5)
            t_tcp = got.lines[-1]["t"]
            block("tcp", True)
            time.sleep(2.0)
            block("tcp", False)
            t_tcp_end = got.lines[-1]["t"]
            before_block = max((w["request_max"] for w in _between(got.lines, 0, t_tcp)), default=-1)
            time.sleep(2.0)
            t_udp = got.lines[-1]["t"]
            block("udp", True)
            time.sleep(2.0)
            block("udp", False)
            t_udp_end = got.lines[-1]["t"]
            time.sleep(2.0)
            sub.wait(timeout=20)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
            for p in procs:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()

    lines = got.lines
    normal = _between(lines, t_tcp - 1.0, t_tcp)
    per_window = sum(w["sample"] for w in normal) / max(len(normal), 1)
    assert per_window > 5, f"too few samples before any block: {normal}"
    # TCP blocked: samples go on (UDP), requests stop
    tcp_mid = _between(lines, t_tcp + 0.4, t_tcp_end - 0.3)
    assert tcp_mid, lines
    assert sum(w["sample"] for w in tcp_mid) > 0.5 * per_window * len(tcp_mid), f"samples waited on TCP: {tcp_mid}"
    assert sum(w["request"] for w in tcp_mid) <= 2, f"requests arrived while TCP was blocked: {tcp_mid}"
    # after TCP is back, the requests queued meanwhile arrive, in order, none lost
    after_tcp = _between(lines, t_tcp_end, t_udp)
    assert max(w["request_max"] for w in after_tcp) > before_block + 300, after_tcp
    assert sum(w["request"] for w in after_tcp) >= 300
    # UDP blocked: samples stop, requests go on
    udp_mid = _between(lines, t_udp + 0.4, t_udp_end - 0.3)
    assert udp_mid, lines
    assert sum(w["sample"] for w in udp_mid) <= 0.05 * per_window * len(udp_mid), f"samples not on UDP: {udp_mid}"
    assert sum(w["request"] for w in udp_mid) > 0.5 * per_window * len(udp_mid), f"requests stalled: {udp_mid}"
    # UDP back: samples resume within a second
    resumed = [w for w in _between(lines, t_udp_end, t_udp_end + 1.0) if w["sample"] > 0]
    assert resumed, _between(lines, t_udp_end, t_udp_end + 2.0)


def test_a_session_reports_the_links_its_samples_and_requests_really_use():
    from rig_runner import free_tcp_port

    from agents import link_report
    from agents.zenoh_session import open_session

    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_session(ZenohConfig(mode="router", listen=(endpoint,), sample_link="udp"))
    try:
        both = open_session(ZenohConfig(mode="client", connect=(endpoint,), sample_link="udp"))
        tcp = open_session(ZenohConfig(mode="client", connect=(endpoint,), sample_link="off"))
        try:
            assert link_report.paths(both) == ("udp", "tcp")
            assert link_report.paths(tcp) == ("tcp", "tcp")
        finally:
            both.close()
            tcp.close()
    finally:
        router.close()
    assert link_report.paths_of([]) == ("", "")
