"""The impaired link of ``igbt netbench``: the pure per-packet logic, then real packets.

server/netbench/impairment.py decides each packet's fate; server/netbench/tun_link.py moves real
IP packets between two network namespaces through it. The namespace tests send UDP and TCP
between the namespaces with the product's own relay in between and check what arrives, and when.
Only lower bounds are asserted on time (a delay line cannot deliver early, however loaded the
machine); upper bounds are generous.
"""

from __future__ import annotations

import itertools
import random
import subprocess
import sys
import textwrap

import msgspec
import pytest

from server.netbench import netns
from server.netbench.impairment import Direction, Impairment


def _direction(**kw) -> Direction:
    return Direction(Impairment(**kw), random.Random(7))


# -- pure logic ---------------------------------------------------------------------------------------
def test_a_clean_direction_passes_every_packet_at_once():
    d = _direction()
    assert [d.admit(t, 100) for t in (0.0, 0.001, 0.002)] == [[0.0], [0.001], [0.002]]
    assert d.stats.sent == d.stats.arrived == 3


def test_delay_holds_each_packet_exactly_and_jitter_never_reorders():
    d = _direction(delay_ms=10)
    assert d.admit(1.0, 100) == [pytest.approx(1.010)]
    j = _direction(delay_ms=10, jitter_ms=8)
    times = [j.admit(i * 0.001, 100)[0] for i in range(2000)]
    assert times == sorted(times)
    delays = [t - i * 0.001 for i, t in enumerate(times)]
    assert min(delays) >= 0.002 - 1e-9 and max(delays) <= 0.018 + 0.008
    assert 0.009 < sum(delays) / len(delays) < 0.016


def test_loss_duplicate_and_cut_decide_how_often_a_packet_leaves():
    lossy = _direction(loss=0.1)
    sent = sum(len(lossy.admit(i * 1e-3, 100)) for i in range(10000))
    assert 8700 < sent < 9300 and lossy.stats.lost == 10000 - sent
    dup = _direction(duplicate=0.2)
    assert 11700 < sum(len(dup.admit(i * 1e-3, 100)) for i in range(10000)) < 12300
    cut = _direction(cut=True, delay_ms=5)
    assert all(cut.admit(i * 1e-3, 100) == [] for i in range(10)) and cut.stats.cut == 10


def test_reordered_packets_overtake_the_ones_held_before_them():
    d = _direction(delay_ms=20, reorder=0.25)
    times = [d.admit(i * 0.001, 100)[0] for i in range(400)]
    overtakes = sum(1 for a, b in itertools.pairwise(times) if b < a)
    assert overtakes > 50 and d.stats.reordered > 50


def test_a_rate_cap_spaces_packets_by_their_size_and_drops_at_a_full_queue():
    d = _direction(rate_kbit_s=800, queue_packets=5)  # 1000 bytes take 10 ms at 800 kbit/s
    times = [d.admit(0.0, 1000) for _ in range(8)]
    assert [t[0] for t in times[:5]] == pytest.approx([0.01, 0.02, 0.03, 0.04, 0.05])
    assert times[5:] == [[], [], []] and d.stats.queue_full == 3
    assert d.admit(0.1, 1000) == [pytest.approx(0.11)]  # the queue drained meanwhile


@pytest.mark.parametrize(
    ("field", "value", "says"),
    [
        ("delay_ms", -1.0, "0 to"),
        ("loss", 5.0, "probability"),
        ("jitter_ms", float("nan"), "0 to"),
        ("rate_kbit_s", -3.0, "kbit/s"),
        ("queue_packets", 0, "1 to"),
    ],
)
def test_a_bad_impairment_names_the_field(field, value, says):
    with pytest.raises(ValueError, match=field) as err:
        Impairment(**{field: value})
    assert says in str(err.value)
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert({"delay": 3}, Impairment)


def test_describe_is_short():
    assert Impairment(delay_ms=10, jitter_ms=5, loss=0.05).describe() == "10 ms +-5 ms, 5 % loss"
    assert Impairment(cut=True).describe() == "cut"


# -- real packets between two namespaces -------------------------------------------------------------
ECHO = textwrap.dedent(
    """
    import socket, sys
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind((sys.argv[1], 9000))
    print("ready", flush=True)
    while True:
        data, peer = s.recvfrom(2048); s.sendto(data, peer)
    """
)
PING = textwrap.dedent(
    """
    import json, socket, sys, time
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.settimeout(float(sys.argv[3]))
    rtts, lost = [], 0
    for i in range(int(sys.argv[2])):
        t0 = time.monotonic(); s.sendto(str(i).encode(), (sys.argv[1], 9000))
        try:
            while s.recv(2048) != str(i).encode():
                pass
            rtts.append(time.monotonic() - t0)
        except socket.timeout:
            lost += 1
    print(json.dumps({"rtts": rtts, "lost": lost}))
    """
)
SINK = textwrap.dedent(
    """
    import hashlib, socket, sys
    srv = socket.socket(); srv.bind((sys.argv[1], 9001)); srv.listen(1); print("ready", flush=True)
    c, _ = srv.accept(); h = hashlib.sha256(); n = 0
    while chunk := c.recv(65536):
        h.update(chunk); n += len(chunk)
    print(n, h.hexdigest(), flush=True)
    """
)
SEND = textwrap.dedent(
    """
    import hashlib, random, socket, sys, time
    data = random.Random(3).randbytes(int(sys.argv[2])); c = socket.create_connection((sys.argv[1], 9001), timeout=30)
    t0 = time.monotonic(); c.sendall(data); c.shutdown(socket.SHUT_WR); c.recv(1)
    print(time.monotonic() - t0, hashlib.sha256(data).hexdigest(), flush=True)
    """
)


@pytest.fixture
def pair():
    why = netns.unavailable(need_iptables=False)
    if why:
        pytest.skip(why)
    with netns.Topology(["x", "y"]) as topo:
        yield topo, topo.impaired_link("x", "y", seed=11)


def _server(topo, role: str, code: str, addr: str) -> subprocess.Popen:
    p = subprocess.Popen(topo.exec_argv(role, [sys.executable, "-c", code, addr]), stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    return p


def _ping(topo, link, n: int, timeout_s: float = 1.0) -> dict:
    import json

    out = topo.run("x", [sys.executable, "-c", PING, link.b_addr, str(n), str(timeout_s)]).stdout
    return json.loads(out)


@pytest.mark.system
def test_udp_meets_the_delay_and_loss_of_each_direction(pair):
    topo, link = pair
    echo = _server(topo, "y", ECHO, link.b_addr)
    try:
        clean = _ping(topo, link, 20)
        assert clean["lost"] == 0 and min(clean["rtts"]) < 0.02
        link.set(Impairment(delay_ms=15), Impairment(delay_ms=25))
        delayed = _ping(topo, link, 20)
        assert delayed["lost"] == 0
        assert min(delayed["rtts"]) >= 0.040 - 1e-3 and sorted(delayed["rtts"])[10] < 0.040 + 0.100
        link.set(Impairment(loss=0.3), Impairment())
        lossy = _ping(topo, link, 100, timeout_s=0.15)  # short: ~30 pings go unanswered
        assert 12 < lossy["lost"] < 50, lossy["lost"]
        stats = link.stats()
        # the pings the link dropped went unanswered; the link may also drop a packet of the kernel's
        # own (IPv6 neighbour discovery), and a very late echo counts as lost too
        assert stats["a_to_b"]["lost"] - 3 <= lossy["lost"] <= stats["a_to_b"]["lost"] + 8, (lossy, stats)
        assert stats["b_to_a"]["lost"] == 0
    finally:
        echo.kill()


@pytest.mark.system
def test_tcp_recovers_real_losses_and_a_rate_cap_paces_it(pair):
    topo, link = pair
    link.both(Impairment(loss=0.05, delay_ms=2))
    sink = _server(topo, "y", SINK, link.b_addr)
    sent = topo.run("x", [sys.executable, "-c", SEND, link.b_addr, "300000"]).stdout.split()
    got = sink.communicate(timeout=60)[0].split()
    assert got == ["300000", sent[1]], "TCP did not deliver every byte intact through the losses"
    assert link.stats()["a_to_b"]["lost"] > 0
    link.both(Impairment(rate_kbit_s=1000))  # 200 kB at 1 Mbit/s: at least 1.6 s
    sink = _server(topo, "y", SINK, link.b_addr)
    sent = topo.run("x", [sys.executable, "-c", SEND, link.b_addr, "200000"]).stdout.split()
    sink.communicate(timeout=60)
    assert float(sent[0]) >= 1.5, f"a 1 Mbit/s link moved 200 kB in {float(sent[0]):.2f} s"
