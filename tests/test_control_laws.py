"""The three control laws and the IGBT gate (paper Eq. 1-6)."""

import numpy as np
import pytest

from server.control.laws import (
    ArmReading,
    ControlMode,
    CouplingParams,
    compute_commands,
    gate_limit,
    input_gate,
)


def state(q, i=None):
    q = np.asarray(q, dtype=float)
    return ArmReading(q, np.zeros_like(q), np.zeros_like(q) if i is None else np.asarray(i, dtype=float))


def test_input_gate_is_a_symmetric_clamp():
    u = np.array([-3.0, -1.0, -0.2, 0.0, 0.2, 1.0, 3.0])
    limit = np.full_like(u, 0.5)
    gated = input_gate(u, limit)
    np.testing.assert_allclose(gated, [-0.5, -0.5, -0.2, 0.0, 0.2, 0.5, 0.5])
    np.testing.assert_allclose(input_gate(-u, limit), -gated)


def test_gate_limit_is_abs_of_scaled_follower_input_minus_feedforward():
    u_f = np.array([0.3, -0.3, 1.0])
    u_ff = np.array([0.1, 0.1, 1.0])
    alpha = np.array([2.0, 2.0, 5.0])
    np.testing.assert_allclose(gate_limit(u_f, u_ff, alpha), [0.4, 0.8, 0.0])
    # Negative alpha (reversed mounting) still gives a non-negative gate.
    np.testing.assert_allclose(gate_limit(u_f, u_ff, -alpha), [0.4, 0.8, 0.0])


def test_igbt_commands_gate_the_leader_with_the_follower_current():
    params = CouplingParams(
        alpha=np.array([1.0, 0.5]),
        beta=np.array([1.0, 2.0]),
        leader_current_limit_a=np.array([1.0, 0.1]),
        follower_current_limit_a=np.array([3.0, 3.0]),
    )
    leader = state([0.2, 0.4])
    follower = state([0.1, 1.0], i=[0.6, -0.8])
    u_ff = np.array([0.2, 0.0])
    lead, foll = compute_commands(ControlMode.IGBT, leader, follower, params, u_ff)
    assert lead.servo == "position"
    np.testing.assert_allclose(lead.goal_position_rad, [0.1, 0.5])  # y_f / beta
    # |alpha (i_f - i_ff)| = [0.4, 0.4], capped by the leader's own limit [1.0, 0.1].
    np.testing.assert_allclose(lead.goal_current_a, [0.4, 0.1])
    assert foll.servo == "position"
    np.testing.assert_allclose(foll.goal_position_rad, [0.2, 0.8])  # beta * y_l
    np.testing.assert_allclose(foll.goal_current_a, [3.0, 3.0])  # full limit


def test_igbt_without_feedforward_current_closes_the_gate_in_free_space():
    params = CouplingParams.uniform(3, leader_current_limit_a=2.0, follower_current_limit_a=2.0)
    lead, _ = compute_commands(
        ControlMode.IGBT,
        state([0, 0, 0]),
        state([0, 0, 0], i=[0.5, -0.5, 0.0]),
        params,
        u_ff=np.array([0.5, -0.5, 0.0]),
    )
    np.testing.assert_allclose(lead.goal_current_a, 0.0)


def test_spbt_is_igbt_with_the_gate_wide_open():
    params = CouplingParams.uniform(2, leader_current_limit_a=1.5, follower_current_limit_a=2.0)
    lead, foll = compute_commands(ControlMode.SPBT, state([0.1, 0.2]), state([0.3, 0.4], i=[0.0, 0.0]), params)
    assert lead.servo == "position"
    np.testing.assert_allclose(lead.goal_current_a, 1.5)
    np.testing.assert_allclose(lead.goal_position_rad, [0.3, 0.4])
    np.testing.assert_allclose(foll.goal_position_rad, [0.1, 0.2])


def test_frbt_drives_the_leader_with_minus_the_follower_current():
    params = CouplingParams(
        alpha=np.array([1.0, 2.0, 1.0]),
        beta=np.ones(3),
        leader_current_limit_a=np.array([5.0, 5.0, 0.25]),
        follower_current_limit_a=np.full(3, 5.0),
    )
    lead, foll = compute_commands(
        ControlMode.FRBT, state([0, 0, 0]), state([0, 0, 0], i=[0.3, -0.2, 1.0]), params, u_ff=np.array([0.1, 0.0, 0.0])
    )
    assert lead.servo == "current"
    np.testing.assert_allclose(lead.goal_current_a, [-0.2, 0.4, -0.25])  # last one clamped to the limit
    assert foll.servo == "position"


def test_switching_between_spbt_and_igbt_keeps_the_leader_servo():
    assert ControlMode.SPBT.leader_servo == ControlMode.IGBT.leader_servo == "position"
    assert ControlMode.FRBT.leader_servo == "current"


def test_mode_parse_names_the_valid_modes():
    assert ControlMode.parse("IGBT") is ControlMode.IGBT
    with pytest.raises(ValueError, match="spbt, frbt, igbt"):
        ControlMode.parse("bilateral")


def test_coupling_params_reject_zero_beta_and_length_mismatch():
    with pytest.raises(ValueError, match="beta"):
        CouplingParams(np.ones(2), np.array([1.0, 0.0]), np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="joints"):
        CouplingParams(np.ones(2), np.ones(3), np.ones(2), np.ones(2))
