"""server.ui.contact_view on a real (loopback) viser server: the tip-force arrow and the gate discs.

The inputs are real wire messages as the UI receives them: the follower's ArmState, the
coordinator's PairStatus and the emulator's SimWorldState. The currents are those a static arm
draws against a known tip force (through the same URDF), so the arrow must show that force.
tests/test_ui_browser.py::test_the_contact_arrow_shows_in_the_page draws it in Chromium.
"""

import time
from pathlib import Path

import numpy as np
import pytest
import viser
from rig_runner import free_tcp_port

from agents import messages as wire
from agents.config import load_rig
from server.contact import ContactEstimator
from server.gravity import GravityModel, full_current_limit_a
from server.ui.contact_view import ARROW_M_PER_N, GATE_MIN_SCALE, GATE_STEPS, ContactView, joint_node
from server.ui.scene import RigScene

ROOT = Path(__file__).resolve().parent.parent
OMX = ROOT / "configs" / "openmanipulator_x.toml"
XM430 = ROOT / "configs" / "xm430_pair.toml"
Q = [0.2, 0.5, -0.3, 0.9, 0.0]


@pytest.fixture()
def server():
    s = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def rig():
    return load_rig(OMX)


def _state(arm: str, q: list[float], current: list[float]) -> wire.ArmState:
    n = len(q)
    return wire.ArmState(
        seq=1,
        stamp_ns=time.time_ns(),
        arm=arm,
        q_rad=q,
        dq_rad_s=[0.0] * n,
        current_a=current,
        hardware_error=[0] * n,
        servo=["position"] * n,
        torque_on=[True] * n,
        goal_position_rad=q,
        goal_current_a=[0.0] * n,
    )


def _status(gate: list[float], ff: list[float]) -> wire.CoordinatorStatus:
    n = len(gate)
    pair = wire.PairStatus(
        name="pair",
        gate_a=gate,
        feedforward_a=ff,
        follower_current_a=[0.0] * n,
        leader_current_a=[0.0] * n,
        gated_off=False,
    )
    return wire.CoordinatorStatus(
        seq=1,
        stamp_ns=time.time_ns(),
        rig="openmanipulator_x",
        mode="igbt",
        feedforward=True,
        stopped=False,
        pairs=[pair],
        rate_hz=100.0,
        state_age_ms={},
        latency_ms={},
        rejected={},
        alive={},
        faults=[],
    )


def _world(force: list[float], frame: str) -> wire.SimWorldState:
    return wire.SimWorldState(
        seq=1,
        stamp_ns=time.time_ns(),
        arm="follower",
        q_rad=Q,
        dq_rad_s=[0.0] * 5,
        contact_torque_n_m=[0.0] * 5,
        external_torque_n_m=[0.0] * 5,
        sim_time_s=1.0,
        contact_force_n=force,
        contact_frame=frame,
    )


def _inputs(rig, force_n: np.ndarray) -> tuple[dict, wire.CoordinatorStatus]:
    """The follower's currents against ``force_n`` at its tip, and the status with its feedforward."""
    foll = rig.arm("follower")
    urdf = rig.resolve(foll.urdf)
    models = [j.model for j in foll.bus.joints]
    est = ContactEstimator(urdf, foll.joint_names, models)
    ff = GravityModel(urdf, foll.joint_names, models).current_a(np.array(Q))
    current = ff - est.jacobian(Q).T @ force_n / est.kt
    return {"follower": _state("follower", Q, current.tolist())}, _status([0.0] * 5, ff.tolist())


def test_the_arrow_shows_the_tip_force_from_the_tip(server, rig):
    scene = RigScene(server, rig)
    view = ContactView(server, rig, scene)
    force = np.array([0.5, -1.0, 2.0])
    states, status = _inputs(rig, force)
    assert view.update(states, status, {}) >= 1
    assert np.allclose(view.force_n("pair"), force, rtol=0.02, atol=0.02)
    arrow = view.pairs["pair"].estimate.handle
    assert arrow.visible
    tail, head = np.asarray(arrow.points[0], dtype=float)
    tip = view.pairs["pair"].estimator.position_m(Q)
    assert np.allclose(tail, tip, atol=1e-6)
    assert np.allclose((head - tail) / ARROW_M_PER_N, force, rtol=0.02, atol=0.02)  # 2 cm per newton
    assert view.pairs["pair"].estimate.label.text == f"{np.linalg.norm(force):.1f} N"
    assert not view.pairs["pair"].truth.handle.visible  # no world: no ground truth


def test_the_arrow_is_resent_only_past_the_threshold_and_hidden_below_the_limit(server, rig):
    scene = RigScene(server, rig)
    view = ContactView(server, rig, scene)
    states, status = _inputs(rig, np.array([0.0, 0.0, 2.0]))
    view.update(states, status, {})
    states2, status2 = _inputs(rig, np.array([0.0, 0.0, 2.05]))  # 1 mm longer: below 3 mm
    assert view.update(states2, status2, {}) == 0
    states3, status3 = _inputs(rig, np.array([0.0, 0.0, 2.5]))  # 1 cm longer
    assert view.update(states3, status3, {}) == 1
    states4, status4 = _inputs(rig, np.array([0.0, 0.0, 0.2]))  # below 0.5 N: hidden
    assert view.update(states4, status4, {}) == 1
    assert not view.pairs["pair"].estimate.handle.visible
    assert view.update(states4, status4, {}) == 0  # and not hidden again


def test_the_emulators_true_force_is_drawn_beside_it_when_on_the_tip(server, rig):
    scene = RigScene(server, rig)
    view = ContactView(server, rig, scene)
    states, status = _inputs(rig, np.array([0.0, 0.0, 2.0]))
    view.update(states, status, {"follower": _world([0.0, 0.0, 2.2], "ee_link")})
    truth = view.pairs["pair"].truth.handle
    assert truth.visible
    tail, head = np.asarray(truth.points[0], dtype=float)
    assert np.allclose((head - tail) / ARROW_M_PER_N, [0.0, 0.0, 2.2], atol=1e-4)
    view.update(states, status, {"follower": _world([0.0, 0.0, 2.2], "link5")})  # on the wrist: not comparable
    assert not truth.visible


def test_the_gate_discs_grow_with_the_gate_relative_to_the_limit(server, rig):
    scene = RigScene(server, rig)
    view = ContactView(server, rig, scene)
    lead = rig.arm("leader")
    limit = full_current_limit_a([j.model for j in lead.bus.joints])
    gates = view.pairs["pair"].gates
    assert gates is not None and all(d is not None for d in gates.discs)
    node = joint_node(scene.arms["leader"], "joint2")
    assert node is not None and gates.discs[1].name == f"{node}/gate"
    states, status = _inputs(rig, np.zeros(3))
    gate = [0.0, 0.1 * limit[1], limit[2], 0.01 * limit[3], 0.0]
    status.pairs[0].gate_a[:] = gate
    view.update(states, status, {})
    steps = view.gate_steps("pair")
    assert steps[0] == 0 and steps[3] == 0 and steps[4] == 0  # closed or under 2 %: hidden
    assert steps[1] == round(np.sqrt(0.1) * GATE_STEPS) and steps[2] == GATE_STEPS
    assert not gates.discs[0].visible and gates.discs[1].visible
    assert gates.discs[2].scale == pytest.approx(1.0)
    assert gates.discs[1].scale == pytest.approx(GATE_MIN_SCALE + (1 - GATE_MIN_SCALE) * steps[1] / GATE_STEPS)
    red, green, _ = gates.discs[2].color
    assert red > green  # wide open: red
    assert view.update(states, status, {}) == 0  # unchanged: nothing sent


def test_a_one_joint_rig_gets_an_arrow_and_a_disc(server):
    rig = load_rig(XM430)
    view = ContactView(server, rig, RigScene(server, rig))
    pc = view.pairs[rig.pairs[0].name]
    assert pc.estimator is not None and pc.estimator.frame_name == "ee_link"
    assert pc.gates is not None and len(pc.gates.discs) == 1 and pc.gates.discs[0] is not None
