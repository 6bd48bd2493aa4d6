"""server.ui.telemetry: trace ring buffers, and real Zenoh subscriptions on loopback."""

import time
from pathlib import Path

import numpy as np
import pytest
from rig_runner import free_tcp_port

from agents import messages as wire
from agents.config import load_rig
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import wait_for
from server.ui.telemetry import TRACE_FIELDS, Telemetry, TraceBuffer

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "xm430_pair.toml"


def test_trace_buffer_keeps_the_newest_window_in_order():
    buf = TraceBuffer(n_joints=2, window_s=1.0, rate_hz=10.0)
    assert buf.capacity == 11
    for k in range(25):
        values = np.full((len(TRACE_FIELDS), 2), float(k))
        values[:, 1] = -k
        buf.append(0.1 * k, values)
    t, v = buf.snapshot(0)
    assert buf.appended == 25
    assert np.all(np.diff(t) > 0), "oldest first"
    assert t[-1] == pytest.approx(2.4)
    assert t[0] >= t[-1] - 1.0 - 1e-9
    assert v["gate_a"][-1] == 24.0 and v["leader_q_rad"][0] == pytest.approx(t[0] * 10)
    _, v1 = buf.snapshot(1)
    assert v1["follower_current_a"][-1] == -24.0


def test_empty_trace_buffer_snapshot_is_empty():
    t, v = TraceBuffer(n_joints=1).snapshot(0)
    assert t.size == 0 and all(a.size == 0 for a in v.values())


@pytest.fixture()
def sessions():
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = open_session(ZenohConfig(mode="peer", listen=(ep,)))
    b = open_session(ZenohConfig(mode="peer", connect=(ep,)))
    yield a, b
    b.close()
    a.close()


def _state(arm: str, seq: int, q: float, current: float) -> wire.ArmState:
    return wire.ArmState(
        seq=seq,
        stamp_ns=time.time_ns(),
        arm=arm,
        q_rad=[q],
        dq_rad_s=[0.0],
        current_a=[current],
        hardware_error=[0],
        servo=["position"],
        torque_on=[True],
        goal_position_rad=[q],
        goal_current_a=[1.0],
        tick_rate_hz=500.0,
    )


def test_telemetry_stores_latest_states_rejects_bad_ones_and_samples_traces(sessions):
    sender, ui = sessions
    rig = load_rig(CONFIG)
    tel = Telemetry(rig, ui, trace_rate_hz=20.0)
    try:
        token = sender.liveliness().declare_token(wire.key(rig.name, "alive", "leader"))
        assert wait_for(lambda: tel.alive()["leader"], 5), tel.alive()
        pub_l = sender.declare_publisher(wire.key(rig.name, "leader", "state"))
        pub_f = sender.declare_publisher(wire.key(rig.name, "follower", "state"))
        pub_s = sender.declare_publisher(wire.key(rig.name, "coordinator", "status"))
        status = wire.CoordinatorStatus(
            seq=1,
            stamp_ns=time.time_ns(),
            rig=rig.name,
            mode="igbt",
            feedforward=False,
            stopped=False,
            pairs=[
                wire.PairStatus(
                    name="pair",
                    gate_a=[0.3],
                    feedforward_a=[0.05],
                    follower_current_a=[0.35],
                    leader_current_a=[0.1],
                    gated_off=False,
                )
            ],
            rate_hz=500.0,
            state_age_ms={},
            latency_ms={},
            rejected={},
            alive={},
            faults=[],
        )

        seq = iter(range(1, 1000))

        def publish():
            k = next(seq)
            pub_l.put(wire.encode(_state("leader", k, 0.4, 0.1)))
            pub_f.put(wire.encode(_state("follower", k, 0.38, 0.35)))
            pub_s.put(wire.encode(status))

        assert wait_for(
            lambda: (
                (publish() or True)
                and tel.state("follower") is not None
                and tel.status() is not None
                and tel.state("leader") is not None
            ),
            5,
        )
        assert tel.state("leader").q_rad == [0.4]
        # An older seq, a wrong arm, a wrong joint count and garbage are rejected and counted.
        last = tel.state("leader").seq
        pub_l.put(wire.encode(_state("leader", last, 9.0, 0.0)))
        pub_l.put(wire.encode(_state("follower", last + 5, 9.0, 0.0)))
        two = _state("leader", last + 6, 0.0, 0.0)
        two.q_rad = [0.0, 1.0]
        pub_l.put(wire.encode(two))
        pub_l.put(b"\x93garbage")
        assert wait_for(lambda: sum(tel.rejected().values()) >= 4, 5), tel.rejected()
        rej = tel.rejected()
        assert rej.get("ArmState.out_of_order") == 1 and rej.get("ArmState.wrong_arm") == 1
        assert rej.get("ArmState.joint_count") == 1
        assert tel.state("leader").q_rad == [0.4], "a rejected state replaced the good one"
        n0 = tel.traces["pair"].appended
        assert wait_for(lambda: tel.traces["pair"].appended >= n0 + 3, 5), "the sampler does not run"
        _t, v = tel.snapshot("pair", 0)
        assert v["gate_a"][-1] == pytest.approx(0.3) and v["feedforward_a"][-1] == pytest.approx(0.05)
        assert v["leader_q_rad"][-1] == pytest.approx(0.4) and v["follower_current_a"][-1] == pytest.approx(0.35)
        token.undeclare()
        assert wait_for(lambda: not tel.alive()["leader"], 5), "liveliness loss not seen"
    finally:
        tel.close()
