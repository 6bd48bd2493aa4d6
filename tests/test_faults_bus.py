"""Fault suite, bus faults (issue 8, scenarios 1, 2 and 6) on the emulated XM430 pair: real router,
coordinator and agent processes, `igbt emulate` buses, faults injected through the emulators' Zenoh
side channel (igbt/<rig>/<arm>/sim/fault). Each test asserts the safe outcome, measures the time to
reach it and records it for docs/reliability.md (tests/support/reliability.py)."""

from __future__ import annotations

import time

import pytest
from fault_rig import engaged, inject, pair, recover, run  # noqa: F401 (run: the fixture)
from reliability import Stopwatch, record

from agents.dynamixel.table import HardwareError
from server.launcher import wait_for

pytestmark = [pytest.mark.slow, pytest.mark.system]


def test_1_sporadic_bus_errors_are_retried_then_past_the_budget_the_pair_gates_off(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    errors0 = obs.states["follower"].bus_errors
    inject(run, "follower", "drop", count=2)
    inject(run, "follower", "corrupt", count=2)
    assert wait_for(lambda: obs.states["follower"].bus_errors >= errors0 + 4, 5), "the errors were not seen"
    time.sleep(0.3)
    f = obs.states["follower"]
    assert not f.fault and not pair(run).gated_off, f"sporadic errors must be ridden through: {f.fault}"
    # Past the error budget (5 retries per tick): the agent faults, the pair's gate closes, and the
    # coordinator's status names the arm.
    sw = Stopwatch().start()
    inject(run, "follower", "drop", count=40)
    gated_ms = sw.until(lambda: pair(run).gated_off, 10)
    assert gated_ms is not None, "the pair never gated off"
    assert wait_for(lambda: "follower" in pair(run).reason, 5), pair(run).reason
    leader = obs.states["leader"]
    assert wait_for(lambda: obs.states["leader"].goal_current_a == [0.0], 5), "the leader's gate is not closed"
    # The bus answers again once the drops are used up: no automatic recovery.
    assert wait_for(lambda: "answers again" in obs.states["follower"].fault, 20), obs.states["follower"].fault
    time.sleep(0.5)
    assert pair(run).gated_off and obs.states["follower"].holding
    recover(run, "follower")
    assert wait_for(lambda: engaged(run), 20), (obs.states["follower"].fault, pair(run).reason)
    record(
        1,
        "sporadic no-status / CRC errors, then past the error budget",
        "retried within the tick (no hold); past the budget: fault, gate closed, status names the bus; "
        "re-armed only on recover",
        f"gate closed {gated_ms:.0f} ms after the bus went silent",
        True,
        gate_off_ms=gated_ms,
        retried_errors=4,
    )
    assert leader is not None


def test_2_unplugged_follower_bus_latches_a_fault_until_an_operator_recovers(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    q_before = obs.worlds["follower"].q_rad[0]
    sw = Stopwatch().start()
    inject(run, "follower", "unplug")
    t = sw.first(
        {
            "fault": lambda: bool(obs.states["follower"].fault),
            "gate": lambda: pair(run).gated_off,
            "alive": lambda: not obs.status.alive.get("follower", True),
            "leader": lambda: obs.states["leader"].holding,
        },
        10,
    )
    fault_ms, gate_ms, alive_ms = t["fault"], t["gate"], t["alive"]
    assert fault_ms is not None and gate_ms is not None and alive_ms is not None
    fault = obs.states["follower"].fault
    assert "BusCommunicationError" in fault or "ErrorBudgetExceeded" in fault, fault
    assert wait_for(lambda: obs.states["leader"].goal_current_a == [0.0], 5)
    inject(run, "follower", "replug")
    assert wait_for(lambda: "answers again" in obs.states["follower"].fault, 20), obs.states["follower"].fault
    time.sleep(1.0)
    assert pair(run).gated_off, "a replugged bus must not re-arm by itself"
    t_rec = Stopwatch().start()
    recover(run, "follower")
    rec_ms = t_rec.until(lambda: engaged(run), 20)
    assert rec_ms is not None, (obs.states["follower"].fault, pair(run).reason)
    assert obs.status.alive.get("follower"), "liveliness not back after recovery"
    # Goal = Present before torque on: the follower did not jump when it re-armed.
    assert abs(obs.worlds["follower"].q_rad[0] - q_before) < 0.05
    record(
        2,
        "follower bus unplugged mid-teleop, then replugged",
        "typed fault, liveliness lost, leader gate closed; re-armed only on recover, Goal = Present first",
        f"gate closed {gate_ms:.0f} ms (leader holds, gate shut, {t['leader']:.0f} ms), typed fault {fault_ms:.0f} ms, "
        f"liveliness lost {alive_ms:.0f} ms; "
        f"re-armed {rec_ms:.0f} ms after recover",
        True,
        fault_ms=fault_ms,
        gate_off_ms=gate_ms,
        liveliness_lost_ms=alive_ms,
        recover_ms=rec_ms,
    )


@pytest.mark.parametrize(
    "fault,bit",
    [
        ("overload", HardwareError.OVERLOAD),
        ("overheat", HardwareError.OVERHEATING),
        ("electrical_shock", HardwareError.ELECTRICAL_SHOCK),
    ],
)
def test_6_a_hardware_error_latches_the_arm_safe_until_a_reboot_on_request(run, fault, bit):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    dxl_id = run.rig.arm("follower").bus.joints[0].dxl_id
    sw = Stopwatch().start()
    inject(run, "follower", fault, dxl_id=dxl_id)
    recovered = False
    try:
        t = sw.first(
            {
                "latched": lambda: bool(obs.states["follower"].hardware_error[0] & bit),
                "gate": lambda: pair(run).gated_off,
            },
            10,
        )
        assert None not in t.values(), (t, obs.states["follower"].hardware_error, pair(run).reason)
        safe_ms = max(t.values())
        f = obs.states["follower"]
        assert "joint1" in f.fault and f"ID {dxl_id}" in f.fault and f.holding, (f.fault, f.holding, f.hold_reason)
        assert wait_for(lambda: obs.states["leader"].goal_current_a == [0.0], 5)
        time.sleep(1.0)
        assert obs.states["follower"].hardware_error[0] & bit, "the error must stay latched until a reboot"
        sw_r = Stopwatch().start()
        recover(run, "follower")
        rec_ms = sw_r.until(lambda: engaged(run) and obs.states["follower"].hardware_error == [0], 20)
        assert rec_ms is not None, obs.states["follower"].fault
        recovered = True
    finally:
        if not recovered:  # leave the shared rig usable for the next case (and this one's rerun)
            recover(run, "follower")
            wait_for(lambda: engaged(run), 20)
    record(
        6,
        f"hardware error on a joint: {fault}",
        "that arm latches safe, the error decoded per joint, reboot only on request",
        f"latched and gated off in {safe_ms:.0f} ms; rebooted and re-armed {rec_ms:.0f} ms after recover",
        True,
        safe_ms=safe_ms,
        recover_ms=rec_ms,
    )
