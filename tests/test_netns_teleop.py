"""Teleop across machines: each agent in its own network namespace, the router and the
coordinator in a third, over impaired links (server/netbench/rig.py draws the topology).

Each arm's link is a pair of TUN devices joined by the product's own relay
(server/netbench/tun_link.py), which delays, drops and cuts real IP packets per direction, so TCP
meets real losses and the agents' UDP sample link (agents/zenoh_session.py) real lost datagrams:
- delay: 10 ms in each direction of both links;
- loss: 5 % of the packets in each direction of both links;
- cut: every packet of the follower's link dropped for 1 s.

The figures each test measures are printed at the end of the module (run with ``-s``)
and written to the JSON file named by ``IGBT_NETNS_JSON`` if set; docs/multi-host.md
records them (``igbt netbench`` measures the whole matrix). ``IGBT_NETNS_RIG`` runs the module on
another rig config, ``IGBT_NETNS_SET`` changes settings in it (JSON, e.g. ``{"deadman_ms": "150.0"}``),
``IGBT_NETNS_SAMPLE_LINK=off`` keeps the states and commands on TCP (as before issue 16).
Skips unless root with ``ip netns`` and ``iptables``.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import pytest
from reliability import record

from server.netbench.impairment import Impairment
from server.netbench.netns import Topology, sweep_stale, unavailable
from server.netbench.rig import EMULATED_BUS_TOLERANCE, NetnsRig, cut_follower_link, measure, rig_variant

CONFIG = Path(os.environ.get("IGBT_NETNS_RIG", Path(__file__).resolve().parents[1] / "configs" / "xm430_pair.toml"))
BUS_TOLERANCE = EMULATED_BUS_TOLERANCE
# Settings to change (JSON {"key": "TOML value"}), e.g. '{"deadman_ms": "150.0", "stale_ms": "100.0"}'.
SETTINGS = json.loads(os.environ.get("IGBT_NETNS_SET", "{}"))
# How the agents reach the router: a key of server/netbench/rig.py's TRANSPORTS ("auto": UDP samples beside TCP).
SAMPLE_LINK = os.environ.get("IGBT_NETNS_SAMPLE_LINK", "auto")
# Niceness of the rig's processes (e.g. -10 to measure the network rather than a busy machine).
NICE = int(os.environ.get("IGBT_NETNS_NICE", "0"))
WINDOW_S = 5.0
RESULTS: dict[str, dict] = {}

pytestmark = [pytest.mark.slow, pytest.mark.system]


@pytest.fixture(scope="module")
def netns_ok() -> None:
    why = unavailable()
    if why:
        pytest.skip(why)
    sweep_stale()


@pytest.fixture(scope="module")
def rig(netns_ok, tmp_path_factory):
    config = rig_variant(CONFIG, tmp_path_factory.mktemp("netns") / CONFIG.name, SETTINGS, BUS_TOLERANCE)
    with NetnsRig(config, nice=NICE, transport=SAMPLE_LINK, seed=5) as r:
        r.start_operator()
        time.sleep(3.0)  # past the start-up burst of every process
        yield r
    _report()


def _report() -> None:
    if not RESULTS:
        return
    print(f"\nacross-machines figures ({CONFIG.name}, settings {SETTINGS}, sample link {SAMPLE_LINK}, nice {NICE}):")
    for name, figures in RESULTS.items():
        print(f"  {name}: {json.dumps(figures)}")
    if os.environ.get("IGBT_NETNS_JSON"):
        Path(os.environ["IGBT_NETNS_JSON"]).write_text(
            json.dumps(
                {
                    "config": str(CONFIG),
                    "settings": SETTINGS,
                    "bus": BUS_TOLERANCE,
                    "sample_link": SAMPLE_LINK,
                    "nice": NICE,
                    **RESULTS,
                },
                indent=1,
            )
        )


def _window(rig: NetnsRig, name: str, delay_ms: float, loss: float) -> dict:
    rig.impair(Impairment(delay_ms=delay_ms, loss=loss))
    time.sleep(1.0)
    figures = measure(rig, WINDOW_S)
    RESULTS[name] = {"delay_ms": delay_ms, "loss": loss, **figures}
    return figures


def test_namespaces_are_private_and_removed(netns_ok):
    """The helper itself: addresses only inside our namespaces, iptables rules there, all gone after."""
    host_links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    with Topology(["a", "b"]) as t:
        lk = t.link("a", "b")
        names = list(t.ns.values())
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert all(n in listed for n in names)
        assert lk.a_addr in t.run("a", ["ip", "-o", "addr"]).stdout
        assert lk.b_addr in t.run("b", ["ip", "-o", "addr"]).stdout
        # The host namespace gained no interface and no 10.213 address.
        assert subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout == host_links
        assert "10.213." not in subprocess.run(["ip", "-o", "addr"], capture_output=True, text=True).stdout
        t.set_loss("a", "b", 0.05)
        assert "statistic" in t.run("a", ["iptables", "-S", "INPUT"]).stdout
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(n in listed for n in names), "a namespace survived its topology"


def _assert_teleop_works(rig: NetnsRig, f: dict, what: str) -> None:
    """The pair works: engaged for a good part of the window, the follower moves with the
    leader while engaged, nobody died.

    Deliberately loose: on 2 shared cores the emulated buses and the Python processes are
    starved now and then, which shows up as holds even on a perfect network; the figures
    (docs/multi-host.md) say how much.
    """
    dead = [p.name for _, p in rig.procs if p.proc.poll() is not None]
    assert not dead, f"{what}: processes died: {dead}\n{rig.tails()}"
    assert f["leader_motion_rms_rad"] > 0.005, f"{what}: the virtual operator did not move the leader: {f}"
    assert f["follower_states"] > 0 and f["latency_samples"] > 0, f"{what}: no states or no commands: {f}"
    assert f["gated_off_fraction"] < 0.75, f"{what}: the pair was gated off nearly all the time: {f}"
    assert f["follower_held_ms"] < 0.75 * f["window_s"] * 1e3, f"{what}: the follower held nearly all the time: {f}"
    assert f["follower_motion_rms_rad"] > 0.3 * f["leader_motion_rms_rad"], f"{what}: the follower stood still: {f}"
    assert f["engaged_correlation"] > 0.3, f"{what}: the engaged follower did not move with the leader: {f}"


def test_teleop_follows_across_namespaces(rig):
    """No impairment: the links forward every packet at once."""
    f = _window(rig, "0 ms, 0 %", 0.0, 0.0)
    _assert_teleop_works(rig, f, "no impairment")
    assert f["dropped_packets"] == 0


def test_each_impairment_alone(rig):
    """Delay alone (10 ms each way on both links), then loss alone (5 % each way)."""
    d = _window(rig, "10 ms, 0 %", 10.0, 0.0)
    assert d["latency_p50_ms"] >= 20.0, f"the delay was not applied (follower -> leader crosses two links): {d}"
    _assert_teleop_works(rig, d, "10 ms delay")
    loss = _window(rig, "0 ms, 5 %", 0.0, 0.05)
    assert loss["dropped_packets"] > 0, "the links dropped nothing"
    _assert_teleop_works(rig, loss, "5 % loss")


def test_teleop_keeps_working_at_10ms_delay_and_5pct_loss(rig):
    """Both: 10 ms and 5 % loss in each direction of both links."""
    f = _window(rig, "10 ms, 5 %", 10.0, 0.05)
    st = rig.statuses[-1]  # what the coordinator saw of the links, at the end of the window
    rig.impair()
    delay = st.delay_ms["pair"]
    assert 15.0 <= delay <= 80.0, f"two 10 ms links, yet the coordinator measured {delay} ms: {st.links}"
    if SAMPLE_LINK == "auto":
        assert st.links["follower"].samples == "udp" and st.links["leader"].samples == "udp", st.links
    assert 0.0 < st.links["follower"].loss < 0.2, f"5 % loss on the follower's link: {st.links['follower']}"
    assert not any("deadman" in w for w in st.warnings), st.warnings  # ~24 ms old commands, 50 ms deadman
    assert f["dropped_packets"] > 0, "the links dropped nothing"
    assert f["latency_p50_ms"] >= 20.0, f"the delay was not applied: {f}"
    _assert_teleop_works(rig, f, "10 ms delay and 5 % loss")


def test_a_cut_link_trips_the_deadman_and_gates_the_pair_off(rig):
    """Cut: every packet of the follower's link dropped for 1 s, then none."""
    rig.impair()
    time.sleep(1.0)
    c = cut_follower_link(rig, down_s=1.0)
    RESULTS["cut follower link"] = c
    assert c["follower_hold_ms"] is not None, f"the follower never held: {c}"
    assert c["deadman_trip_ms"] is not None, f"the follower never held on its deadman: {c}"
    assert "deadman" in c["deadman_reason"]
    assert c["follower_held_through_cut"], "the follower acted on something while its link was cut"
    assert c["coordinator_gate_off_ms"] is not None and "follower" in c["coordinator_reason"], c
    assert c["leader_gate_closed_ms"] is not None, f"the leader's gate never closed: {c}"
    assert c["recovered"], f"teleop did not resume after the link came back: {c}"
    record(
        4,
        "network partition: the follower's machine cut off (network namespaces, link down 1 s)",
        "the follower's own deadman holds it, the coordinator gates the pair off, the leader's gate closes",
        f"follower deadman {c['deadman_trip_ms']:.0f} ms, gate off {c['coordinator_gate_off_ms']:.0f} ms, "
        f"leader gate closed {c['leader_gate_closed_ms']:.0f} ms; resumed after the link came back",
        True,
        deadman_ms=c["deadman_trip_ms"],
        gate_off_ms=c["coordinator_gate_off_ms"],
        leader_closed_ms=c["leader_gate_closed_ms"],
    )
