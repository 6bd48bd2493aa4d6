"""SingleLinkWorld: the paper's actuator-module bench (link, friction, gravity, one-sided obstacle)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agents.errors import ConfigError
from agents.sim.plant import LinkPlant
from agents.sim.single_link import SingleLinkWorld
from agents.sim.world_config import FrictionConfig, SingleLinkConfig, StopSide

J = 1.0e-3
D = 1.0e-2


def run(world: SingleLinkWorld, torque: float, dt_s: float, seconds: float) -> None:
    motor = np.full(world.n_joints, torque)
    for _ in range(round(seconds / dt_s)):
        world.step(motor, dt_s)


def test_matches_link_plant_with_friction_gravity_and_obstacle_off() -> None:
    cfg = SingleLinkConfig(n_links=3, link_inertia_kg_m2=0.6e-3, rotor_inertia_kg_m2=0.4e-3, q0_rad=0.2)
    world = SingleLinkWorld(cfg)
    plant = LinkPlant(3, inertia_kg_m2=J, damping_n_m_s_per_rad=D, q0_rad=0.2)
    rng = np.random.default_rng(7)
    for _ in range(3000):
        tau = rng.normal(0.0, 0.05, 3)
        world.step(tau, 1e-4)
        plant.step(tau, 1e-4)
    assert np.allclose(world.q_rad, plant.q_rad, rtol=1e-12, atol=1e-14)
    assert np.allclose(world.dq_rad_s, plant.dq_rad_s, rtol=1e-12, atol=1e-14)
    assert np.ptp(world.q_rad) > 0.0  # the links really moved, differently
    assert np.all(world.contact_torque_n_m() == 0.0)


def test_external_torque_adds_to_the_motor_torque() -> None:
    a, b = SingleLinkWorld(), SingleLinkWorld()
    a.external_torque_n_m[:] = 0.02
    run(a, 0.01, 1e-4, 0.1)
    run(b, 0.03, 1e-4, 0.1)
    assert a.q_rad == pytest.approx(b.q_rad, rel=1e-12)
    assert a.q_rad[0] > 0.0


@pytest.mark.parametrize("side", ["upper", "lower"])
def test_obstacle_stops_the_link_and_balances_the_push(side: StopSide) -> None:
    k = 500.0
    sign = 1.0 if side == "upper" else -1.0
    cfg = SingleLinkConfig(obstacle_rad=sign * 0.5, obstacle_side=side, obstacle_stiffness_n_m_per_rad=k)
    world = SingleLinkWorld(cfg)
    push = sign * 0.1
    run(world, push, 1e-4, 1.5)
    assert abs(world.dq_rad_s[0]) < 1e-6
    assert world.q_rad[0] == pytest.approx(sign * (0.5 + 0.1 / k), abs=1e-6)
    assert world.contact_torque_n_m()[0] == pytest.approx(-push, rel=1e-4)


def test_link_passes_freely_on_the_open_side_of_the_obstacle() -> None:
    world = SingleLinkWorld(SingleLinkConfig(obstacle_rad=0.5, obstacle_side="upper"))
    run(world, -0.1, 1e-4, 1.0)
    assert world.q_rad[0] < -1.0
    assert world.contact_torque_n_m()[0] == 0.0


def test_contact_never_pulls_when_the_link_bounces_off() -> None:
    cfg = SingleLinkConfig(obstacle_rad=0.0, obstacle_damping_n_m_s_per_rad=1.0, q0_rad=-0.2)
    world = SingleLinkWorld(cfg)
    world.reset(-0.2, 5.0)  # flying at the obstacle
    torques = []
    for _ in range(4000):
        world.step(np.zeros(1), 1e-4)
        torques.append(world.contact_torque_n_m()[0])
    torques_arr = np.array(torques)
    assert torques_arr.min() < -0.1  # it hit
    assert torques_arr.max() <= 1e-9  # never pulled towards the obstacle
    assert world.dq_rad_s[0] < 0.0  # and bounced back


@pytest.mark.parametrize("dt_s", [1e-3, 1e-4])
def test_paper_stiff_environment_is_stable_at_emulator_rates(dt_s: float) -> None:
    cfg = SingleLinkConfig(obstacle_rad=0.3, obstacle_stiffness_n_m_per_rad=1e4, obstacle_damping_n_m_s_per_rad=0.0)
    world = SingleLinkWorld(cfg)
    world.reset(0.0, 3.0)
    peak = 0.0
    for _ in range(round(0.5 / dt_s)):
        world.step(np.full(1, 0.05), dt_s)
        peak = max(peak, world.q_rad[0])
    assert np.isfinite(world.q_rad[0])
    # Energy bound: 0.5 J v0^2 + work of the push cannot compress the spring further than this.
    max_pen = math.sqrt(2 * (0.5 * J * 9.0 + 0.05 * 0.4) / 1e4) + 0.05 / 1e4
    assert peak < 0.3 + 1.2 * max_pen
    assert world.q_rad[0] > 0.2


def test_coulomb_friction_holds_a_small_push() -> None:
    fc = 0.05
    cfg = SingleLinkConfig(
        friction=FrictionConfig(viscous_n_m_s_per_rad=0.0, coulomb_n_m=fc, stiction_velocity_rad_s=1e-3)
    )
    world = SingleLinkWorld(cfg)
    run(world, 0.8 * fc, 1e-3, 1.0)
    assert 0.0 <= world.q_rad[0] < 1e-3 * 1.0  # creep is bounded by the stiction band
    assert abs(world.dq_rad_s[0]) <= 1e-3


def test_coulomb_friction_subtracts_from_a_large_push() -> None:
    fc = 0.05
    cfg = SingleLinkConfig(friction=FrictionConfig(viscous_n_m_s_per_rad=0.0, coulomb_n_m=fc))
    world = SingleLinkWorld(cfg)
    run(world, 3 * fc, 1e-4, 0.2)
    assert world.dq_rad_s[0] == pytest.approx(2 * fc / J * 0.2, rel=1e-2)


@pytest.mark.parametrize("dt_s", [1e-3, 1e-4])
def test_coulomb_friction_stops_the_link_without_chatter(dt_s: float) -> None:
    cfg = SingleLinkConfig(friction=FrictionConfig(viscous_n_m_s_per_rad=0.0, coulomb_n_m=0.05))
    world = SingleLinkWorld(cfg)
    world.reset(0.0, 2.0)
    speeds = []
    for _ in range(round(0.2 / dt_s)):
        world.step(np.zeros(1), dt_s)
        speeds.append(world.dq_rad_s[0])
    speeds_arr = np.array(speeds)
    assert np.all(speeds_arr >= 0.0)  # never reversed
    assert np.all(np.diff(speeds_arr) <= 0.0)  # monotone decay
    assert speeds_arr[-1] < 1e-3
    # It stops after about v0 J / Fc = 40 ms, having travelled about v0^2 J / (2 Fc) = 0.04 rad.
    assert world.q_rad[0] == pytest.approx(0.04, rel=0.05)


def _pendulum(**kwargs: object) -> SingleLinkWorld:
    base: dict[str, object] = {"link_mass_kg": 0.1, "com_distance_m": 0.1, "tilt_rad": math.pi / 2}
    base.update(kwargs)
    return SingleLinkWorld(SingleLinkConfig(**base))  # type: ignore[arg-type]


def test_horizontal_link_feels_no_gravity() -> None:
    world = SingleLinkWorld(SingleLinkConfig(link_mass_kg=0.1, com_distance_m=0.1))
    assert world.gravity_torque_n_m() == pytest.approx([0.0])
    run(world, 0.0, 1e-3, 0.5)
    assert world.q_rad[0] == 0.0


def test_gravity_compensated_link_holds_and_uncompensated_falls() -> None:
    held = _pendulum(q0_rad=0.3)
    for _ in range(2000):
        held.step(held.gravity_torque_n_m(), 5e-4)
    assert held.q_rad[0] == pytest.approx(0.3, abs=1e-9)

    falling = _pendulum(q0_rad=0.3, friction=FrictionConfig(viscous_n_m_s_per_rad=0.05))
    run(falling, 0.0, 5e-4, 3.0)
    assert falling.q_rad[0] == pytest.approx(-math.pi / 2, abs=1e-2)  # hangs straight down
    assert falling.gravity_torque_n_m(np.array([0.0]))[0] == pytest.approx(0.1 * 9.81 * 0.1)  # holding torque


def test_energy_does_not_grow_without_damping() -> None:
    world = _pendulum(friction=FrictionConfig(), q0_rad=0.0)
    mgl = 0.1 * 9.81 * 0.1

    def energy() -> float:
        return 0.5 * J * world.dq_rad_s[0] ** 2 + mgl * math.sin(world.q_rad[0])

    e0 = energy()
    drift = 0.0
    for _ in range(20000):
        world.step(np.zeros(1), 1e-4)
        drift = max(drift, abs(energy() - e0))
    assert drift < 0.01 * mgl
    assert world.q_rad.min() < -1.0  # it did swing


def test_config_rejects_nonsense() -> None:
    with pytest.raises(ConfigError, match="link_inertia_kg_m2"):
        SingleLinkConfig(link_inertia_kg_m2=0.0)
    with pytest.raises(ConfigError, match="n_links"):
        SingleLinkConfig(n_links=0)
    with pytest.raises(ConfigError, match="obstacle_side"):
        SingleLinkConfig(obstacle_side="left")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="obstacle_rad"):
        SingleLinkConfig(obstacle_rad=math.nan)
