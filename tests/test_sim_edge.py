"""The edge-controller model and the link plant (agents/sim/edge.py, plant.py)."""

import numpy as np
import pytest

from agents.dynamixel.modes import OperatingMode
from agents.sim.edge import EdgeController, EdgeGains
from agents.sim.plant import LinkPlant

DT = 1e-4


def settle(edge, plant, external, steps):
    for _ in range(steps):
        u = edge.step(plant.q_rad, DT)
        plant.step(u + external, DT)
    return plant.q_rad


@pytest.mark.parametrize("derivative_on", ["error", "measurement"])
@pytest.mark.parametrize("kp", [10.0, 40.0])
def test_static_stiffness_under_constant_torque_equals_kp(derivative_on, kp):
    edge = EdgeController(1, EdgeGains(kp_a_per_rad=kp, kd_a_s_per_rad=2.0, derivative_on=derivative_on), np.inf)
    plant = LinkPlant(1, 1e-3, 1e-2)
    torque = 0.05
    q = settle(edge, plant, np.array([torque]), 30000)
    assert q[0] == pytest.approx(torque / kp, rel=1e-3)  # deflection = tau / Kp
    assert edge.u_a[0] == pytest.approx(-torque, rel=1e-3)


def test_integrator_removes_the_static_deflection():
    gains = EdgeGains(kp_a_per_rad=10.0, kd_a_s_per_rad=2.0, ki_a_per_rad_s=50.0, derivative_on="measurement")
    edge = EdgeController(1, gains, np.inf)
    plant = LinkPlant(1, 1e-3, 1e-2)
    q = settle(edge, plant, np.array([0.05]), 60000)
    assert abs(q[0]) < 2e-4


def test_current_based_position_limits_the_output_to_goal_current():
    edge = EdgeController(3, EdgeGains(kp_a_per_rad=10.0, kd_a_s_per_rad=0.0), current_limit_a=2.0)
    edge.set_goals(
        mode=int(OperatingMode.CURRENT_BASED_POSITION),
        goal_position_rad=np.array([1.0, -1.0, 1.0]),
        goal_current_a=np.array([0.3, -0.3, 0.0]),
    )
    u = edge.step(np.zeros(3), DT)
    np.testing.assert_allclose(u, [0.3, -0.3, 0.0])  # |Goal Current| is the limit, a zero gate is shut


def test_position_mode_uses_the_full_current_limit_and_current_mode_the_goal():
    edge = EdgeController(2, EdgeGains(kp_a_per_rad=10.0, kd_a_s_per_rad=0.0), current_limit_a=np.array([2.0, 1.0]))
    edge.set_goals(
        mode=np.array([int(OperatingMode.POSITION), int(OperatingMode.CURRENT)]),
        goal_position_rad=np.array([1.0, 1.0]),
        goal_current_a=np.array([0.1, -5.0]),
    )
    np.testing.assert_allclose(edge.step(np.zeros(2), DT), [2.0, -1.0])


def test_pwm_and_velocity_modes_produce_no_current_here():
    edge = EdgeController(2, EdgeGains(kp_a_per_rad=10.0, kd_a_s_per_rad=0.0), current_limit_a=1.0)
    edge.set_goals(
        mode=np.array([int(OperatingMode.PWM), int(OperatingMode.VELOCITY)]),
        goal_position_rad=np.ones(2),
        goal_current_a=np.ones(2),
    )
    np.testing.assert_allclose(edge.step(np.zeros(2), DT), 0.0)


def test_derivative_on_error_kicks_on_a_goal_step_and_measurement_does_not():
    kicks = {}
    for on in ("error", "measurement"):
        edge = EdgeController(1, EdgeGains(kp_a_per_rad=10.0, kd_a_s_per_rad=2.0, derivative_on=on), np.inf)
        edge.step(np.zeros(1), DT)  # primes with goal 0: no kick
        assert edge.u_a[0] == 0.0
        edge.set_goals(goal_position_rad=np.array([0.01]))
        kicks[on] = edge.step(np.zeros(1), DT)[0]
    assert kicks["measurement"] == pytest.approx(10.0 * 0.01)
    assert kicks["error"] == pytest.approx(10.0 * 0.01 + 2.0 * 0.01 / DT)


def test_derivative_filter_spreads_the_kick():
    gains = EdgeGains(kp_a_per_rad=0.0, kd_a_s_per_rad=2.0, derivative_on="error", derivative_filter_hz=200.0)
    edge = EdgeController(1, gains, np.inf)
    edge.step(np.zeros(1), DT)
    edge.set_goals(goal_position_rad=np.array([0.01]))
    first = edge.step(np.zeros(1), DT)[0]
    second = edge.step(np.zeros(1), DT)[0]
    assert 0 < second < first < 2.0 * 0.01 / DT


def test_gains_validation_names_the_valid_choices():
    with pytest.raises(ValueError, match="'error' or 'measurement'"):
        EdgeGains(kp_a_per_rad=1.0, kd_a_s_per_rad=0.0, derivative_on="velocity")
    with pytest.raises(ValueError, match="derivative_filter_hz"):
        EdgeGains(kp_a_per_rad=1.0, kd_a_s_per_rad=0.0, derivative_filter_hz=-1.0)


def test_link_plant_reaches_the_viscous_terminal_speed():
    plant = LinkPlant(1, 1e-3, 1e-2)
    for _ in range(20000):
        plant.step(np.array([0.01]), DT)
    assert plant.dq_rad_s[0] == pytest.approx(0.01 / 1e-2, rel=1e-3)  # f / D
