"""The agent's safety rules (agents/safety.py): hold, clamps, engage by refusing or ramping."""

import math

import numpy as np
import pytest

from agents.config import ArmConfig
from agents.dynamixel.config import BusConfig, JointConfig
from agents.messages import ArmCommand
from agents.safety import GoalShaper


def arm(role="follower", **over):
    joints = tuple(
        JointConfig(name=f"j{i}", dxl_id=i + 1, model="XM430-W350", min_rad=-1.0, max_rad=1.0) for i in range(2)
    )
    return ArmConfig(
        role=role,
        bus=BusConfig(port="/dev/null", joints=joints),
        rate_hz=100.0,
        max_step_rad=0.05,
        start_tolerance_rad=0.1,
        ramp_speed_rad_s=1.0,
        **over,
    )


def cmd(q, i=(1.0, 1.0), servo="position", seq=1, hold=False, arm_name="follower"):
    return ArmCommand(
        seq=seq, stamp_ns=0, arm=arm_name, servo=servo, goal_position_rad=list(q), goal_current_a=list(i), hold=hold
    )


LIMIT = np.array([3.0, 3.0])


def test_follower_without_command_holds_where_the_hold_began():
    s = GoalShaper(arm(), LIMIT)
    g1 = s.shape(np.array([0.2, 0.3]), None, why_not="deadman: no command for 60 ms")
    g2 = s.shape(np.array([0.25, 0.35]), None)  # drifting: the hold target stays put
    assert g1.holding and "deadman" in g1.reason
    np.testing.assert_allclose(g2.goal_position_rad, [0.2, 0.3])
    np.testing.assert_allclose(g2.goal_current_a, LIMIT)


def test_leader_hold_closes_the_gate_where_it_is():
    s = GoalShaper(arm("leader"), LIMIT)
    g = s.shape(np.array([0.4, -0.1]), None)
    assert g.holding and g.servo == "position"
    np.testing.assert_allclose(g.goal_current_a, 0.0)
    np.testing.assert_allclose(g.goal_position_rad, [0.4, -0.1])


def test_goals_are_clamped_to_limits_and_step():
    s = GoalShaper(arm(), LIMIT)
    q = np.array([0.95, 0.0])
    s.shape(q, cmd([0.96, 0.0]))  # engage close to the command
    g = s.shape(q, cmd([5.0, 0.09], i=(9.0, -1.0), seq=2))
    np.testing.assert_allclose(g.goal_position_rad, [1.0, 0.05])  # joint limit, then the step limit
    np.testing.assert_allclose(g.goal_current_a, [3.0, 0.0])  # a gate is in [0, limit]
    assert not g.holding and g.command_seq == 2


def test_a_current_servo_clamps_symmetrically_for_the_leader_only():
    lead = GoalShaper(arm("leader"), LIMIT)
    g = lead.shape(np.zeros(2), cmd([0.0, 0.0], i=(-9.0, 0.5), servo="current", arm_name="leader"))
    assert g.servo == "current"
    np.testing.assert_allclose(g.goal_current_a, [-3.0, 0.5])
    foll = GoalShaper(arm(), LIMIT)
    assert foll.shape(np.zeros(2), cmd([0.0, 0.0], servo="current")).holding


def test_refuse_names_the_far_joints_and_holds():
    s = GoalShaper(arm(start="refuse"), LIMIT)
    g = s.shape(np.array([0.0, 0.0]), cmd([0.5, 0.02]))
    assert g.holding and "j0" in g.reason and "j1" not in g.reason
    np.testing.assert_allclose(g.goal_position_rad, [0.0, 0.0])
    assert not s.shape(np.array([0.0, 0.0]), cmd([0.05, 0.02], seq=2)).holding  # leader brought close


def test_ramp_moves_at_the_ramp_speed_then_engages():
    s = GoalShaper(arm(start="ramp"), LIMIT)
    q = np.array([0.0, 0.0])
    g = s.shape(q, cmd([0.5, 0.0]))
    assert g.holding and "ramping" in g.reason
    np.testing.assert_allclose(g.goal_position_rad, [0.01, 0.0])  # 1 rad/s at 100 Hz
    for k in range(2, 60):
        g = s.shape(g.goal_position_rad, cmd([0.5, 0.0], seq=k))
    assert not g.holding
    assert g.goal_position_rad[0] == pytest.approx(0.5)


def test_hold_request_and_reengage_after_it():
    s = GoalShaper(arm(), LIMIT)
    s.shape(np.zeros(2), cmd([0.0, 0.0]))
    assert s.shape(np.zeros(2), cmd([0.0, 0.0], seq=2, hold=True)).holding
    g = s.shape(np.zeros(2), cmd([0.3, 0.0], seq=3))  # far again after a hold: ramp
    assert g.holding and math.isclose(g.goal_position_rad[0], 0.01)


def test_servo_intents_map_to_operating_modes_per_motor_and_back():
    from agents.dynamixel.modes import OperatingMode, kind_of, mode_for

    assert mode_for("position", True) is OperatingMode.CURRENT_BASED_POSITION
    assert mode_for("current", True) is OperatingMode.CURRENT
    assert mode_for("position", False) is OperatingMode.POSITION  # no current sensing: Goal PWM is the gate
    assert mode_for("current", False) is OperatingMode.PWM
    with pytest.raises(ValueError, match="valid: position, current"):
        mode_for("velocity", True)
    for mode in OperatingMode:
        assert kind_of(int(mode)) == (
            "velocity"
            if mode is OperatingMode.VELOCITY
            else "current"
            if mode in (OperatingMode.CURRENT, OperatingMode.PWM)
            else "position"
        )
    for intent in ("position", "current"):
        assert kind_of(mode_for(intent, True)) == kind_of(mode_for(intent, False)) == intent
