"""The coordinator's state -> command path in one process (real Zenoh session, states handed to
its subscriber callback): the Koch pair's law with gravity feedforward, and the hold when a
command cannot be computed. Its cost is a benchmark (docs/performance.md), not asserted here."""

from __future__ import annotations

import numpy as np
import pytest
from test_wire_hostile import Carrier

from agents import messages as wire
from agents import rig_clock
from agents.config import load_rig, shipped_config
from agents.zenoh_session import ZenohConfig, open_session
from server.coordinator import Coordinator


@pytest.fixture()
def koch():
    rig = load_rig(shipped_config("koch"))
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    coord = Coordinator(rig, session)
    for arm in rig.arms:
        coord.alive[arm] = True
    got: list[wire.ArmCommand] = []
    dec = wire.WireDecoder(wire.ArmCommand)
    sub = session.declare_subscriber(
        wire.key(rig.name, "*", "command"), lambda s: got.append(dec.decode(s.payload.to_bytes()))
    )
    yield coord, got
    sub.undeclare()
    session.close()


def _state(coord: Coordinator, arm: str, seq: int, q: list[float], current: list[float]) -> Carrier:
    n = len(q)
    return Carrier(
        wire.encode(
            wire.ArmState(
                seq=seq,
                stamp_ns=rig_clock.now_ns(),
                instance=7 if arm == "leader" else 8,
                arm=arm,
                q_rad=q,
                dq_rad_s=[0.0] * n,
                current_a=current,
                hardware_error=[0] * n,
                servo=["position"] * n,
                torque_on=[True] * n,
                goal_position_rad=q,
                goal_current_a=[1.0] * n,
            )
        )
    )


def _wait(got: list, n: int) -> None:
    import time

    deadline = time.monotonic() + 5
    while len(got) < n and time.monotonic() < deadline:
        time.sleep(0.01)


def test_a_state_brings_the_other_arms_command_under_igbt_with_gravity(koch) -> None:
    coord, got = koch
    pr = coord.pairs[0]
    q_l = [0.1, 0.2, 1.4, 0.0, 0.0, -0.3]
    q_f = [0.15, 0.25, 1.5, 0.05, 0.0, -0.6]
    cur_f = [0.3, -0.4, 0.2, 0.0, 0.1, 0.05]
    coord._on_state("leader", _state(coord, "leader", 1, q_l, [0.0] * 6))  # no follower state yet: hold
    coord._on_state("follower", _state(coord, "follower", 1, q_f, cur_f))
    coord._on_state("leader", _state(coord, "leader", 2, q_l, [0.0] * 6))
    _wait(got, 3)
    assert [(c.arm, c.hold) for c in got] == [("follower", True), ("leader", False), ("follower", False)]
    leader_cmd, follower_cmd = got[1], got[2]
    assert not pr.gated_off, pr.reason
    np.testing.assert_allclose(follower_cmd.goal_position_rad, pr.beta * np.array(q_l))
    np.testing.assert_allclose(leader_cmd.goal_position_rad, np.array(q_f) / pr.beta)
    ff = pr.gravity.current_a(np.array(q_f))
    assert np.abs(ff).max() > 0.01  # the follower's shoulder and elbow carry weight here
    gate = np.minimum(np.abs(pr.alpha * (np.array(cur_f) - ff)), pr.leader_limit_a)
    np.testing.assert_allclose(leader_cmd.goal_current_a, gate)
    np.testing.assert_allclose(pr.gate_a, np.abs(pr.alpha * (np.array(cur_f) - ff)))
    assert leader_cmd.source_stamp_ns > 0 and not leader_cmd.hold


@pytest.mark.parametrize("beta", [1e-3, 1e-305])
def test_a_command_beyond_the_wire_bounds_holds_the_pair_and_is_counted(koch, beta: float) -> None:
    """beta 1e-3 (the wire's least) makes a follower at 1e4 rad a leader goal of 1e7 rad: finite, but
    every agent's decoder refuses it; 1e-305 (set in-process) overflows to infinity. Both hold here."""
    coord, got = koch
    pr = coord.pairs[0]
    pr.beta = np.full(pr.n, beta)
    coord._on_state("leader", _state(coord, "leader", 1, [0.0] * 6, [0.0] * 6))
    coord._on_state("follower", _state(coord, "follower", 1, [1e4] * 6, [0.0] * 6))
    _wait(got, 2)
    assert len(got) == 2, got  # each published command decoded: none beyond the bounds went out
    assert coord.counts["Coordinator.command_error"] == 1
    assert pr.gated_off and "command not computable" in pr.reason and "beyond the wire's bounds" in pr.reason, pr.reason
    leader_cmd = next(c for c in got if c.arm == "leader")
    assert leader_cmd.hold and leader_cmd.goal_current_a == [0.0] * 6
