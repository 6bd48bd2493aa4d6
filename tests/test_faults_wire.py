"""Fault suite, the wire (issue 8, scenarios 5 and 9) on the emulated XM430 pair: late, duplicated and
reordered samples, and malformed, truncated, NaN/Inf, wrong-length and unknown-field messages on every
key the rig listens to. They are dropped and counted, never acted on or forwarded."""

from __future__ import annotations

import threading
import time

import msgspec
import pytest
from fault_rig import engaged, latest, pair, run  # noqa: F401 (run: the fixture)
from reliability import record
from rig_runner import RigRun

from agents import messages as wire
from server.launcher import wait_for

pytestmark = [pytest.mark.slow, pytest.mark.system]


def rejected(run: RigRun) -> int:
    status = run.observer.status
    assert status is not None, "the coordinator has published no status yet"
    return sum(status.rejected.values())


def _command(seq: int, q: float, stamp_ns: int | None = None) -> bytes:
    now = time.time_ns() if stamp_ns is None else stamp_ns
    return wire.encode(
        wire.ArmCommand(
            seq=seq,
            stamp_ns=now,
            arm="follower",
            servo="position",
            goal_position_rad=[q],
            goal_current_a=[1.0],
            source_stamp_ns=now,
        )
    )


def test_5_late_duplicated_and_reordered_samples_are_dropped_by_sequence_and_age_and_counted(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    # States to the coordinator: a duplicate and an older copy of the follower's newest state.
    newest = obs.states["follower"]
    before = dict(obs.status.rejected)
    key_state = wire.key(run.rig.name, "follower", "state")
    for k in range(10):  # duplicates and older copies (Zenoh may drop a put under load: 9 of 10 must count)
        obs.session.put(key_state, wire.encode(msgspec.structs.replace(newest, seq=max(1, newest.seq - 5 * k))))
        time.sleep(0.005)
    assert wait_for(
        lambda: obs.status.rejected.get("ArmState.out_of_order", 0) >= before.get("ArmState.out_of_order", 0) + 9, 5
    ), (before, obs.status.rejected)
    assert not pair(run).gated_off
    # Commands to the follower, with the coordinator replaced by this test: a stream of good ones
    # (as the coordinator would send) and, in between, duplicated, reordered and late ones.
    latest(run, "coordinator").stop()
    pub = obs.session.declare_publisher(wire.key(run.rig.name, "follower", "command"), express=True)
    q = obs.states["follower"].q_rad[0]
    good = [5_000_000]
    stop = threading.Event()

    def stream():
        while not stop.is_set():
            good[0] += 1
            pub.put(_command(good[0], q))
            time.sleep(0.004)

    t = threading.Thread(target=stream, daemon=True)
    t.start()
    try:
        assert wait_for(lambda: obs.states["follower"].command_seq > 5_000_000, 10), "the good stream never applied"
        r0 = obs.states["follower"].rejected
        n0 = len(obs.history["follower"])
        bad = set()
        for _ in range(5):
            g = good[0]
            for s_ in (g, g - 1, g - 10):  # duplicated and reordered
                pub.put(_command(s_, q + 0.3))
                bad.add(s_)
            late = g + 2  # newer, but sent 2 s ago
            pub.put(_command(late, q + 0.3, stamp_ns=time.time_ns() - 2_000_000_000))
            time.sleep(0.05)
        time.sleep(0.2)
        after = obs.history["follower"][n0:]
        assert after and all(abs(h.goal_position_rad[0] - q) < 0.05 for h in after), (
            "a duplicated, reordered or late command was acted on"
        )
        assert wait_for(lambda: obs.states["follower"].rejected >= r0 + 10, 5), (r0, obs.states["follower"].rejected)
        n_rejected = obs.states["follower"].rejected - r0
    finally:
        stop.set()
        t.join(2)
        pub.undeclare()
        run.start_coordinator()
    assert wait_for(lambda: engaged(run), 30)
    record(
        5,
        "late, duplicated and reordered samples (states and commands injected on the wire)",
        "dropped by sequence and age, counted (CoordinatorStatus.rejected, ArmState.rejected), never acted on",
        f"10 duplicated / reordered states counted by the coordinator; 20 bad commands among a good stream: "
        f"{n_rejected} rejections counted by the follower (a late one is refused on every tick it is the newest), "
        "none applied",
        True,
        rejected_commands=n_rejected,
    )


def _bad_payloads(good: dict) -> list[tuple[str, bytes]]:
    """Ways a message can be wrong, from one good message as a dict."""
    enc = msgspec.msgpack.encode
    out = [("garbage", b"\x93\xff\x00not msgpack"), ("empty", b""), ("truncated", enc(good)[:-7])]
    floats = [k for k, v in good.items() if isinstance(v, list) and v and isinstance(v[0], float)]
    if floats:
        out.append(("NaN", enc({**good, floats[0]: [float("nan")] * len(good[floats[0]])})))
        out.append(("Inf", enc({**good, floats[0]: [float("inf")] * len(good[floats[0]])})))
        out.append(("wrong length", enc({**good, floats[0]: good[floats[0]] * 3})))
    out.append(("unknown field", enc({**good, "sneaky": 1})))
    out.append(("missing field", enc({k: v for k, v in good.items() if k != "seq"})))
    out.append(("wrong type", enc({**good, "seq": "one"})))
    out.append(("other schema", enc({**good, "schema": 99})))
    return out


def test_9_malformed_messages_on_every_key_are_rejected_counted_and_never_forwarded(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    name = run.rig.name
    now = time.time_ns()
    state = msgspec.to_builtins(obs.states["follower"])
    state["seq"] = 10**12
    command = msgspec.to_builtins(
        wire.ArmCommand(
            seq=10**12, stamp_ns=now, arm="follower", servo="position", goal_position_rad=[1.2], goal_current_a=[9.0]
        )
    )
    control = msgspec.to_builtins(wire.ControlRequest(seq=10**12, stamp_ns=now, mode="frbt", stop=True))
    operator = msgspec.to_builtins(wire.SimOperatorInput(seq=10**12, stamp_ns=now, arm="leader", torque_n_m=[0.5]))
    rec = msgspec.to_builtins(wire.RecorderControl(seq=10**12, stamp_ns=now, action="record"))
    keys = {
        wire.key(name, "follower", "state"): state,
        wire.key(name, "leader", "state"): {**state, "arm": "leader"},
        wire.key(name, "follower", "command"): command,
        wire.key(name, "control"): control,
        wire.key(name, "leader", "sim", "operator"): operator,
        wire.key(name, "recorder", "control"): rec,
    }
    coord0, agent0 = rejected(run), obs.states["follower"].rejected
    sent = 0
    for key, good in keys.items():
        for _, payload in _bad_payloads(good):
            obs.session.put(key, payload)
            sent += 1
            time.sleep(0.002)
    time.sleep(0.5)
    # Never acted on: the mode, the stop, the follower's goal and the leader are as before.
    settings = obs.settings()
    assert settings.mode == run.rig.coordinator.mode and not settings.stopped, settings
    f = obs.states["follower"]
    assert f.command_seq < 10**12 and f.goal_position_rad[0] < 1.0, f
    assert engaged(run), (f.hold_reason, pair(run).reason)
    assert abs(obs.worlds["leader"].q_rad[0]) < 0.3, "a malformed operator push moved the leader"
    # Counted: the coordinator (states, control) and the follower agent (commands, control).
    assert wait_for(lambda: rejected(run) - coord0 >= 3 * 8, 5), obs.status.rejected
    assert wait_for(lambda: obs.states["follower"].rejected - agent0 >= 2 * 8, 5), obs.states["follower"].rejected
    record(
        9,
        "malformed, truncated, NaN/Inf, wrong-length, unknown-field messages on every key",
        "rejected and counted, never forwarded or acted on",
        f"{sent} bad messages on {len(keys)} keys: coordinator counted {rejected(run) - coord0}, follower "
        f"agent {obs.states['follower'].rejected - agent0}; mode, stop, goals and arms unchanged",
        True,
        sent=sent,
    )
