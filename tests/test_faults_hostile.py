"""Issue 13, against real processes (router, coordinator, agents, `igbt emulate` buses of the
XM430 pair): forged but well-formed states and commands cannot lock the real senders out or steer
the follower, and floods of mode switches cannot make an agent latch a bus fault. The whole
battery, with its table, is `igbt attack` (server/attack.py); this module replays the findings
that lived in the coordinator's and the agents' sequence handling."""

from __future__ import annotations

import threading
import time

import msgspec
import pytest
from fault_rig import engaged, latest, pair, run  # noqa: F401 (run: the fixture)
from rig_runner import RigRun

from agents import messages as wire
from server.launcher import wait_for

pytestmark = [pytest.mark.slow, pytest.mark.system]


def follower_q(run: RigRun) -> float:
    return run.observer.worlds["follower"].q_rad[0]


def alive(run: RigRun) -> bool:
    return all(latest(run, n).proc.poll() is None for n in ("coordinator", "leader", "follower"))


def test_forged_leader_states_neither_lock_the_real_leader_out_nor_steer_the_follower(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    real = obs.states["leader"]
    key = wire.key(run.rig.name, "leader", "state")
    q0 = follower_q(run)
    before = dict(obs.status.rejected)
    far = [real.q_rad[0] + 1.5]
    reasons = set()
    moved = 0.0
    t_end = time.monotonic() + 1.5
    while time.monotonic() < t_end:  # the finding: pairs of forged states (seq 0, then a huge one)
        now = time.time_ns()
        for seq, instance in (
            (0, 4242),
            (wire.SEQ_MAX, 4242),
            (obs.states["leader"].seq + 1, real.instance),
            (wire.SEQ_MAX, real.instance),
        ):
            forged = msgspec.structs.replace(
                obs.states["leader"], seq=seq, instance=instance, stamp_ns=now, q_rad=far, goal_position_rad=far
            )
            obs.session.put(key, wire.encode(forged))
        reasons.add(pair(run).reason)
        moved = max(moved, abs(follower_q(run) - q0))
        time.sleep(0.004)
    rej = obs.status.rejected
    assert rej.get("ArmState.foreign_instance", 0) > before.get("ArmState.foreign_instance", 0) + 50, rej
    assert rej.get("ArmState.seq_jump", 0) > before.get("ArmState.seq_jump", 0) + 50, rej
    # A forger who copies the real instance and runs ahead of it makes the real states duplicates:
    # the coordinator sees two senders behind one instance and gates the pair off.
    assert any("two senders share instance" in r for r in reasons), reasons
    assert moved < 0.3, f"the forged states moved the follower {moved:.3f} rad"
    assert wait_for(lambda: engaged(run), 10), pair(run).reason
    assert alive(run)
    seq_before = obs.states["leader"].seq
    assert wait_for(lambda: obs.status.state_age_ms["leader"] < 100 and obs.states["leader"].seq > seq_before + 50, 5)


def test_forged_commands_with_a_huge_seq_do_not_lock_the_coordinator_out_of_the_follower(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    key = wire.key(run.rig.name, "follower", "command")
    seen: list[wire.ArmCommand] = []
    dec = wire.WireDecoder(wire.ArmCommand)

    def on_command(sample) -> None:
        msg = dec.try_decode(sample.payload.to_bytes())
        if msg is not None and msg.instance != 987654321:
            seen.append(msg)

    sub = obs.session.declare_subscriber(key, on_command)
    try:
        assert wait_for(lambda: len(seen) > 5, 5)
        coord = seen[-1]
        q0 = follower_q(run)
        for instance in (coord.instance, 987654321):
            forged = msgspec.structs.replace(
                coord,
                seq=wire.SEQ_MAX - 1,
                instance=instance,
                stamp_ns=time.time_ns(),
                source_stamp_ns=time.time_ns(),
                goal_position_rad=[coord.goal_position_rad[0] + 1.5],
            )
            for _ in range(20):
                obs.session.put(key, wire.encode(forged))
                time.sleep(0.002)
        applied = obs.states["follower"].command_seq
        assert wait_for(
            lambda: (
                obs.states["follower"].command_seq > applied + 20
                and obs.states["follower"].command_seq < wire.SEQ_MAX - 1
            ),
            5,
        ), "the follower no longer applies the coordinator's commands"
        assert abs(follower_q(run) - q0) < 0.2
        assert engaged(run) or wait_for(lambda: engaged(run), 5)
    finally:
        sub.undeclare()


def test_mode_switches_at_1_khz_leave_no_latched_fault(run):
    obs = run.observer
    assert wait_for(lambda: engaged(run), 20)
    stop = threading.Event()
    sent = [0]

    def flood():
        key = wire.key(run.rig.name, "control")
        k = 0
        t_end = time.monotonic() + 2.0
        while not stop.is_set() and time.monotonic() < t_end:
            k += 1
            msg = wire.ControlRequest(seq=k, stamp_ns=time.time_ns(), mode="frbt" if k % 2 else "igbt")
            obs.session.put(key, wire.encode(msg))
            sent[0] += 1
            time.sleep(0.001)

    t = threading.Thread(target=flood, daemon=True)
    t.start()
    faults = set()
    while t.is_alive():
        for arm in ("leader", "follower"):
            if obs.states[arm].fault:
                faults.add(f"{arm}: {obs.states[arm].fault}")
        time.sleep(0.02)
    stop.set()
    obs.control(mode="igbt")
    assert sent[0] > 500
    assert not faults, faults
    assert alive(run)
    assert wait_for(lambda: engaged(run) and obs.status.mode == "igbt", 10), pair(run).reason
