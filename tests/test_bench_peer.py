"""``igbt bench --peer`` (LeRobot's way of driving a bus beside ours) and the CPU budget line."""

from __future__ import annotations

import math

from agents.config import load_rig
from server.bench import CaseResult, format_budget
from server.bench_peer import format_peer, run_peer


def test_both_loops_drive_the_same_emulated_bus_and_the_ratio_is_printed():
    rig = load_rig("configs/xm430_pair.toml")
    r = run_peer(rig, "follower", 0.5)
    assert r.peer_hz > 0 and r.ours_hz > 0, r  # both loops exchanged (a rate goal would flake under load)
    # No transaction fails, save a stall of the machine (stop 24's CI: one timeout in each loop of
    # ~1750 exchanges at the start of the suite; never in 25 runs alone, nor under stress-ng --cpu 2).
    # A protocol fault fails them all.
    for errors, hz in ((r.peer_errors, r.peer_hz), (r.ours_errors, r.ours_hz)):
        assert errors <= max(1, 0.002 * hz * r.seconds), r
    assert math.isclose(r.ratio, r.ours_hz / r.peer_hz)
    text = format_peer(r)
    assert "LeRobot's way" in text and "Present_Position" in text and "Goal Current and Goal Position" in text


def test_the_budget_line_names_each_unit_of_work():
    r = CaseResult(
        "koch",
        500.0,
        {"leader": 480.0, "follower": 470.0},
        {},
        {},
        3.0,
        9.0,
        {"leader": 30.0},
        {},
        agent_us_per_tick={"leader": 612.5, "follower": 640.0},
        coordinator_us_per_command=310.0,
        emulator_us_per_packet={"leader": 250.0},
        emulator_packets_per_tick={"leader": 2.0},
        router_percent=9.0,
    )
    line = format_budget(r)
    assert "leader 612 us/tick" in line or "leader 613 us/tick" in line
    assert "coordinator 310 us/command" in line and "leader 250 (2.0 packets/tick) us/packet" in line
    assert "router 9 % of a core" in line


def test_a_koch_case_measures_teleop_not_a_holding_follower():
    """The push sways the leader: a constant one wound Koch's shoulder pan to +3.14 rad, beyond the
    follower's limits, and the follower held ("ramp refused") through every window measured."""
    from server.bench import run_case

    seconds = 4.0
    r = run_case(load_rig("configs/koch.toml"), 100.0, seconds, 2.0)
    ticks = r.rate_hz["follower"] * seconds
    assert ticks > 0, r
    assert r.holds["follower"] < 0.5 * ticks, r
    assert r.agent_us_per_tick["follower"] > 0, r
