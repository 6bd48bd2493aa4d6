"""server/link_monitor.py: the coordinator's delay, link figures, delay-aware gate and warnings."""

from __future__ import annotations

import time

import numpy as np
import pytest

from agents import messages as wire
from agents.config import load_rig
from server.control.laws import ArmIntent, ControlMode
from server.link_monitor import LinkMonitor

RIG = load_rig("configs/xm430_pair.toml")  # 250 Hz, deadman 50 ms, stale 50 ms
PAIR = RIG.pairs[0]


def _state(arm: str, seq: int, rtt_ms: float, holding: bool = False, link: str = "udp") -> wire.ArmState:
    return wire.ArmState(
        seq=seq,
        stamp_ns=time.time_ns(),
        instance=7,
        arm=arm,
        q_rad=[0.0],
        dq_rad_s=[0.0],
        current_a=[0.1],
        hardware_error=[0],
        servo=["position"],
        torque_on=[True],
        goal_position_rad=[0.0],
        goal_current_a=[0.5],
        holding=holding,
        clock_rtt_ns=int(rtt_ms * 1e6) if rtt_ms >= 0 else -1,
        sample_link=link,
    )


def _monitor(rtt_l: float, rtt_f: float, **coordinator) -> LinkMonitor:
    import msgspec

    rig = msgspec.structs.replace(RIG, coordinator=msgspec.structs.replace(RIG.coordinator, **coordinator))
    m = LinkMonitor(rig, None)
    m.on_state(_state(PAIR.leader, 0, rtt_l), 0.0)
    m.on_state(_state(PAIR.follower, 0, rtt_f), 0.0)
    return m


def test_the_one_way_delay_is_half_the_two_round_trips_and_none_below_the_threshold():
    assert _monitor(20.0, 30.0).one_way_ms(PAIR) == pytest.approx(25.0)
    assert _monitor(1.0, 1.5).one_way_ms(PAIR) == 0.0  # a LAN: below delay_compensation_min_ms 2
    assert _monitor(-1.0, 30.0).one_way_ms(PAIR) == 0.0  # a clock not synced yet: unknown


def _leader_cmd(gate_a: float) -> ArmIntent:
    return ArmIntent("position", np.array([0.1]), np.array([gate_a]))


def test_the_gate_is_shaped_only_for_igbt_with_a_delay_and_compensation_on():
    m = _monitor(20.0, 30.0)
    shaped = m.shape_leader(ControlMode.IGBT, PAIR, 1, [5.0], _leader_cmd(0.2))
    assert shaped.goal_current_a[0] != pytest.approx(0.2)
    assert shaped.goal_position_rad[0] == 0.1
    for mode in (ControlMode.SPBT,):
        same = m.shape_leader(mode, PAIR, 1, [5.0], _leader_cmd(0.2))
        assert same.goal_current_a[0] == 0.2
    off = _monitor(20.0, 30.0, delay_compensation="off")
    assert off.shape_leader(ControlMode.IGBT, PAIR, 1, [5.0], _leader_cmd(0.2)).goal_current_a[0] == 0.2
    lan = _monitor(0.5, 0.5)
    assert lan.shape_leader(ControlMode.IGBT, PAIR, 1, [5.0], _leader_cmd(0.2)).goal_current_a[0] == 0.2


def test_warnings_name_the_setting_to_raise_and_the_envelope():
    far = _monitor(100.0, 100.0)  # 100 ms between the arms: commands ~104 ms old, states ~54 ms
    text = " | ".join(far.warnings(ControlMode.IGBT))
    assert "commands take about 104 ms" in text and "raise deadman_ms to at least 130" in text
    assert "states arrive about 54 ms old" in text and "raise stale_ms to at least 68" in text
    lan_ish = _monitor(20.0, 20.0)  # 10 ms each link: commands ~24 ms old, inside the 50 ms deadman
    assert not any("deadman" in w or "stale" in w for w in lan_ish.warnings(ControlMode.IGBT))
    assert "envelope" not in text and "oscillation" not in text  # delay-aware IGBT is inside to 100 ms
    plain = _monitor(10.0, 10.0, delay_compensation="off")
    assert any("oscillation" in w for w in plain.warnings(ControlMode.IGBT))  # plain IGBT at 250 Hz: 0 ms
    assert _monitor(0.5, 0.5).warnings(ControlMode.IGBT) == []


def test_links_report_loss_holds_and_the_transport_per_arm():
    m = LinkMonitor(RIG, None)
    for i in range(500):
        if i % 20 == 5:
            continue  # 5 % of the follower's states lost
        m.on_state(_state(PAIR.follower, i, 12.0, holding=(i % 100) < 3), i * 0.004)
    m.on_state(_state(PAIR.leader, 0, 8.0, link="tcp"), 2.0)
    links = m.links(2.0, {"coordinator": 0.0, PAIR.follower: -5000.0})
    f = links[PAIR.follower]
    assert f.loss == pytest.approx(0.05, abs=0.01) and f.samples == "udp" and f.rtt_ms == 12.0
    assert f.clock_offset_ms == -5000.0 and f.holds_per_min > 0
    assert links[PAIR.leader].samples == "tcp" and links["coordinator"].rtt_ms == 0.0
    status_field = wire.CoordinatorStatus.__struct_fields__
    assert "links" in status_field and "warnings" in status_field
