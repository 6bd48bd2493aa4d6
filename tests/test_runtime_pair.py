"""The whole runtime on the emulated XM430 pair: real agent and coordinator processes, real Zenoh,
the real dynamixel-sdk against the emulator. Free motion, contact, live mode switching, stop, deadman."""

import time
from pathlib import Path

import pytest
from rig_runner import RigRun, free_tcp_port

from server.launcher import wait_for

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "xm430_pair.toml"
OBSTACLE_RAD = 0.8  # configs/xm430_pair.toml, arms.follower.sim.single_link.obstacle_rad

pytestmark = [pytest.mark.slow, pytest.mark.system]


@pytest.fixture(scope="module")
def run():
    # The emulated buses run as `igbt emulate` processes (as hardware is outside the agents),
    # not as threads of this test process, where they would share one interpreter lock.
    with RigRun(CONFIG, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True) as r:
        yield r


def q(run, arm):
    return run.observer.worlds[arm].q_rad[0]


def test_follower_follows_in_free_motion_and_the_leader_feels_the_contact(run):
    obs = run.observer
    obs.push("leader", [0.12])
    assert wait_for(lambda: q(run, "leader") > 0.4, 10), "the pushed leader did not move"
    # Free motion: the follower tracks the leader closely (IGBT's gate is nearly shut).
    assert abs(q(run, "leader") - q(run, "follower")) < 0.08
    # Contact: the follower stops at the obstacle; the leader is held near it by the opened gate.
    assert wait_for(lambda: q(run, "follower") > OBSTACLE_RAD - 0.05, 10)
    time.sleep(1.5)
    assert q(run, "follower") < OBSTACLE_RAD + 0.05
    assert q(run, "leader") < OBSTACLE_RAD + 0.15, "the leader passed through: no force feedback"
    gates = []
    for _ in range(25):  # the gate's mean over half a second, not one instant of a lively contact
        gates.append(obs.status.pairs[0].gate_a[0])
        time.sleep(0.02)
    gate = sum(gates) / len(gates)
    assert gate > 0.03, f"the gate should be open in contact, got a mean of {gate} A"
    obs.push("leader", [0.0])


def test_mode_switches_live_to_frbt_and_back(run):
    obs = run.observer
    obs.control(mode="frbt")
    assert wait_for(lambda: obs.states["leader"].servo == ["current"], 5), "leader not in current mode"
    assert obs.settings().mode == "frbt"
    assert wait_for(lambda: obs.status.mode == "frbt", 2)
    obs.control(mode="igbt")
    assert wait_for(lambda: obs.states["leader"].servo == ["position"], 5)
    assert obs.settings().mode == "igbt"


def test_stop_holds_both_arms_and_release_resumes(run):
    obs = run.observer
    obs.control(stop=True)
    assert wait_for(lambda: obs.states["leader"].holding and obs.states["follower"].holding, 3)
    assert obs.states["leader"].goal_current_a == [0.0]  # the leader's gate is shut
    assert "stop" in obs.states["follower"].hold_reason
    obs.control(stop=False)
    assert wait_for(lambda: not obs.states["follower"].holding, 5), obs.states["follower"].hold_reason


def test_coordinator_death_trips_the_agents_deadman(run):
    obs = run.observer
    coord = run.child("coordinator")
    coord.stop()
    assert wait_for(lambda: obs.states["follower"].holding and obs.states["leader"].holding, 3)
    assert "deadman" in obs.states["follower"].hold_reason or "no fresh" in obs.states["follower"].hold_reason
    assert obs.states["leader"].goal_current_a == [0.0]


BIMANUAL = Path(__file__).resolve().parent / "data" / "bimanual_xm430.toml"


def test_bimanual_rig_couples_each_pair_on_its_own():
    """Four agents and four emulated buses on two cores: the emulators get a scheduler priority
    above the rest (as in the rig end-to-end tests) so that a bus answers in time."""
    from rig_runner import RigRun, free_tcp_port

    with RigRun(BIMANUAL, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True, emulator_priority=-5) as r:
        obs = r.observer
        assert {p.name for p in obs.status.pairs} == {"left", "right"}
        # A hand pulls each leader toward +-1 rad with at most 0.2 N m: through a gate-off (a starved
        # tick on two cores) the leader stays inside the follower's limits, so the follower may ramp
        # to it again (a free push wound it up to 30 rad, and a ramp there is refused, issue 13).
        obs.push("left_leader", [0.0], hold_q_rad=[1.0], stiffness_n_m_per_rad=[1.0], max_torque_n_m=[0.2])
        obs.push("right_leader", [0.0], hold_q_rad=[-1.0], stiffness_n_m_per_rad=[1.0], max_torque_n_m=[0.2])
        # Each follower meets its own obstacle (+0.6 for the left, -0.6 for the right).
        assert wait_for(
            lambda: (
                r.observer.worlds["left_follower"].q_rad[0] > 0.55
                and r.observer.worlds["right_follower"].q_rad[0] < -0.55
            ),
            20,
        ), {a: (w.q_rad, r.observer.states[a].hold_reason) for a, w in r.observer.worlds.items()}
        # Each leader moved its own way (contact feel itself is checked on the single pair above).
        assert obs.worlds["left_leader"].q_rad[0] > 0.4 and obs.worlds["right_leader"].q_rad[0] < -0.4
        # Stopping the left leader's agent gates off the left pair only.
        r.child("left_leader").stop()
        assert wait_for(lambda: {p.name: p.gated_off for p in obs.status.pairs} == {"left": True, "right": False}, 5)
        assert "left_leader" in next(p.reason for p in obs.status.pairs if p.name == "left")


def test_agent_sigterm_leaves_the_follower_holding_and_says_so(run):
    import signal as _signal

    follower = run.child("follower")
    if follower.proc.poll() is not None:
        # It already left (a fault earlier in this module, e.g. a starved emulated bus): SIGTERM
        # needs a running agent, so start a fresh one on the same bus.
        run.start_agent("follower")
        follower = [c for _, c in run.launcher.children if c.name == "follower"][-1]
        time.sleep(1.0)
    follower.signal(_signal.SIGTERM)
    code = follower.proc.wait(10)
    out = "\n".join(follower.lines)
    assert code == 0, out[-2000:]
    assert "shut down: holding its present position with torque on" in out
