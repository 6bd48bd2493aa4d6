"""The coordinator's policy input under hostile bytes: everything is taken as a valid target or
counted, and no goal it makes is ever outside the follower's limits or non-finite (issue 19 part 2).

Mutated PolicyAction maps from tests/test_fuzz_wire.py's strategies, fed to a real Coordinator (a
Zenoh peer session of its own) whose pair is in policy source with a follower state in hand.
"""

from __future__ import annotations

import math
import time
from datetime import timedelta

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from test_fuzz_wire import EXAMPLES, Carrier, mutated_maps

from agents import messages as wire
from agents.config import load_rig
from agents.resources import shipped_config


def _one_joint(raw: dict) -> dict:
    raw = dict(raw)
    raw["goal_position_rad"] = [0.1]
    raw["stamp_ns"] = time.time_ns()
    return raw


def _state(seq: int, q: float) -> wire.ArmState:
    return wire.ArmState(
        seq=seq,
        stamp_ns=time.time_ns(),
        arm="follower",
        q_rad=[q],
        dq_rad_s=[0.0],
        current_a=[0.0],
        hardware_error=[0],
        servo=["position"],
        torque_on=[True],
        goal_position_rad=[q],
        goal_current_a=[1.0],
    )


@pytest.fixture(scope="module")
def coordinator():
    from agents.zenoh_session import ZenohConfig, open_session
    from server.coordinator import Coordinator

    rig = load_rig(shipped_config("xm430_pair"))
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    coord = Coordinator(rig, session)
    pr = coord.pairs[0]
    pr.follower.take(_state(1, 0.0))
    coord._switch_source(pr, "policy")
    yield coord
    session.close()


@settings(
    max_examples=min(EXAMPLES, 1000),
    deadline=timedelta(seconds=2),
    derandomize=EXAMPLES <= 1000,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture, HealthCheck.data_too_large],
)
@given(mutated_maps(kinds=(wire.PolicyAction,), base=_one_joint))
def test_policy_inputs_are_taken_or_counted_and_goals_stay_safe(coordinator, case: tuple[type, bytes]) -> None:
    _, payload = case
    pr = coordinator.pairs[0]
    counted = sum(coordinator.counts.values())
    taken = pr.track.taken
    coordinator._on_policy(pr, Carrier(payload))
    assert sum(coordinator.counts.values()) > counted or pr.track.taken > taken  # taken or counted
    goal, why = pr.track.goal(time.monotonic(), np.zeros(1))
    if goal is not None:
        assert all(math.isfinite(g) for g in goal)
        assert np.all(goal >= pr.track.limits.min_rad) and np.all(goal <= pr.track.limits.max_rad)
    else:
        assert why
    # Whatever came, the pair is still in policy source and the status encodes.
    assert pr.source == "policy"
    wire.encode(coordinator.status())


def test_a_valid_action_in_teleop_source_is_counted_not_taken(coordinator) -> None:
    pr = coordinator.pairs[0]
    coordinator._switch_source(pr, "teleop")
    try:
        before = coordinator.counts["PolicyAction.not_policy_source"]
        msg = wire.PolicyAction(seq=10**6, stamp_ns=time.time_ns(), arm="follower", goal_position_rad=[0.2])
        coordinator._on_policy(pr, Carrier(wire.encode(msg)))
        assert coordinator.counts["PolicyAction.not_policy_source"] == before + 1
        assert pr.track.actions == 0  # the switch reset it, and nothing was taken since
    finally:
        coordinator._switch_source(pr, "policy")
