"""The rig clock (agents/rig_clock.py) as pure logic, and its exchange over real Zenoh sessions.

The estimator is fed exchanges simulated on explicit clocks: a reference (the coordinator's rig
time) and a local monotonic clock with a known offset, links with chosen one-way delays. The
Zenoh tests run the real ClockServer and ClockClient on loopback with a local clock the test
offsets and steps.
"""

from __future__ import annotations

import json
import random
import time

import msgspec
import pytest
import zenoh

from agents import messages as wire
from agents import rig_clock
from agents.clock_sync import ClockClient, ClockServer
from agents.rig_clock import STEP_SAMPLES, ClockEstimator, ClockSample, RigClock

MS = 1_000_000
S = 1_000_000_000


def exchange(true_offset_ns: int, t0_local_ns: int, up_ns: int, down_ns: int, server_ns: int = 20_000) -> ClockSample:
    """One NTP exchange: sent at local ``t0``, ``up`` to the reference, ``server`` there, ``down`` back."""
    t1 = t0_local_ns + up_ns + true_offset_ns
    t2 = t1 + server_ns
    t3 = t2 - true_offset_ns + down_ns
    return ClockSample.of(t0_local_ns, t1, t2, t3)


def test_offset_and_round_trip_of_one_exchange() -> None:
    s = exchange(5 * S, 1000 * S, up_ns=2 * MS, down_ns=2 * MS)
    assert s.offset_ns == 5 * S
    assert s.rtt_ns == 4 * MS  # the reference's 20 us of processing are not part of the round trip
    assert s.at_ns == 1000 * S + 4 * MS + 20_000


@pytest.mark.parametrize(("up_ms", "down_ms"), [(1, 9), (9, 1), (0, 30), (25, 0)])
def test_asymmetric_delay_errs_by_half_the_asymmetry_within_half_the_round_trip(up_ms: int, down_ms: int) -> None:
    true = -5 * S
    s = exchange(true, 10 * S, up_ns=up_ms * MS, down_ns=down_ms * MS)
    err = s.offset_ns - true
    assert err == (up_ms - down_ms) * MS // 2
    assert abs(err) <= s.rtt_ns / 2
    assert s.offset_ns - s.rtt_ns // 2 <= true <= s.offset_ns + s.rtt_ns // 2  # the bounds hold the truth


def test_the_estimate_is_the_sample_with_the_smallest_round_trip() -> None:
    rng = random.Random(1)
    true = 5 * S
    est = ClockEstimator()
    t = 100 * S
    for _ in range(40):  # jittery link: 0.2-20 ms each way, asymmetric at random
        est.add(exchange(true, t, rng.randint(200_000, 20 * MS), rng.randint(200_000, 20 * MS)))
        t += 100 * MS
    assert est.best is not None
    assert est.best.rtt_ns == min(s.rtt_ns for s in est._window)
    assert abs(est.best.offset_ns - true) <= est.best.rtt_ns / 2
    assert abs(est.best.offset_ns - true) < 2 * MS  # the best of 40 jittery exchanges is close
    assert est.steps == 0


def test_one_bad_sample_does_not_move_the_estimate_but_a_step_does_within_a_second() -> None:
    true = 5 * S
    est = ClockEstimator()
    t = 0
    for _ in range(20):
        est.add(exchange(true, t, MS, MS))
        t += 100 * MS
    before = est.best
    assert before is not None
    # A lone sample far off (it cannot happen without a step, but a bug elsewhere must not steer us).
    assert not est.add(exchange(true + 3 * S, t, MS, MS))
    assert est.best is before
    t += 100 * MS
    est.add(exchange(true, t, MS, MS))  # back to normal: the odd one is forgotten
    t += 100 * MS
    # The reference steps by -2 s (a suspended machine): samples at 10 Hz from t_step on.
    t_step = t
    stepped = true - 2 * S
    converged_at = None
    while t - t_step < 2 * S:
        est.add(exchange(stepped, t, MS, 3 * MS))
        t += 100 * MS
        assert est.best is not None
        if converged_at is None and abs(est.best.offset_ns - stepped) <= 2 * MS:
            converged_at = est.best.at_ns
    assert converged_at is not None, "the estimator never followed the step"
    assert (converged_at - t_step) / S <= 1.0, f"followed the step only {(converged_at - t_step) / S:.2f} s later"
    assert est.steps == 1
    assert len(est._window) >= STEP_SAMPLES


def test_old_samples_leave_the_window() -> None:
    est = ClockEstimator()
    est.add(exchange(0, 0, 100_000, 100_000))  # a great sample, long ago
    t = 0
    for _ in range(60):
        t += 100 * MS
        est.add(exchange(0, t, 2 * MS, 2 * MS))
    assert est.best is not None and est.best.rtt_ns == 4 * MS  # the 0.2 ms sample aged out


def test_rig_clock_is_the_wall_clock_until_it_has_an_estimate() -> None:
    wall, mono = [1_700_000_000 * S], [50 * S]
    clock = RigClock(mono_ns=lambda: mono[0], wall_ns=lambda: wall[0])
    assert not clock.synced and clock.now_ns() == wall[0] and clock.wall_offset_ns() == 0
    assert clock.rtt_ns == -1
    wall[0] += 3 * S  # the local wall clock steps: before an estimate, rig time follows it (as before)
    assert clock.now_ns() == wall[0]
    ref_now = 1_700_000_005 * S
    clock.set_estimate(ClockSample(ref_now - mono[0], 2 * MS, mono[0]))
    assert clock.now_ns() == ref_now and clock.rtt_ns == 2 * MS and clock.error_ns == MS
    assert clock.wall_offset_ns() == ref_now - wall[0]
    wall[0] -= 10 * S  # a step of the local wall clock now moves nothing but the reported offset
    mono[0] += S
    assert clock.now_ns() == ref_now + S
    assert clock.wall_offset_ns() == ref_now + S - wall[0]


def test_the_reference_ignores_its_wall_clock_steps_and_any_estimate() -> None:
    wall, mono = [1_700_000_000 * S], [50 * S]
    ref = RigClock(mono_ns=lambda: mono[0], wall_ns=lambda: wall[0])
    ref.become_reference()
    assert ref.reference and ref.synced and ref.rtt_ns == 0
    t = ref.now_ns()
    wall[0] += 7 * S  # chrony steps the coordinator's clock
    mono[0] += S
    assert ref.now_ns() == t + S
    assert ref.wall_offset_ns() == -6 * S
    ref.set_estimate(ClockSample(0, MS, mono[0]))
    assert ref.now_ns() == t + S


# -- over Zenoh ---------------------------------------------------------------------------------
def _session(listen: str | None = None, connect: str | None = None) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps([listen]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps([connect]))
    return zenoh.open(conf)


def _wait(pred, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_a_client_five_seconds_off_estimates_the_reference_over_zenoh_and_follows_a_step(endpoint: str) -> None:
    """Real sessions on loopback; the client's monotonic clock is 5 s off, then steps by 2 s."""
    a, b = _session(listen=endpoint), _session(connect=endpoint)
    ref = RigClock()
    skew = [5 * S]
    local = RigClock(mono_ns=lambda: time.monotonic_ns() + skew[0], wall_ns=lambda: time.time_ns() - 5 * S)
    server = ClockServer(a, "clocktest", clock=ref)
    client = ClockClient(b, "clocktest", clock=local, period_s=0.05).start()
    try:
        assert _wait(lambda: local.synced, 10.0), f"no estimate: {client.counts}, {client.unanswered} unanswered"
        time.sleep(0.5)
        err_ms = abs(local.now_ns() - ref.now_ns()) / MS
        assert err_ms <= local.error_ns / MS + 1.0, (err_ms, local.error_ns)
        assert err_ms < 20.0
        assert abs(local.wall_offset_ns() - 5 * S) < 20 * MS  # rig time - this "machine's" wall clock
        skew[0] += 2 * S
        t_step = time.monotonic()
        assert _wait(lambda: abs(local.now_ns() - ref.now_ns()) < 20 * MS, 5.0), "never followed the step"
        took_s = time.monotonic() - t_step
        assert client.estimator.steps == 1
        assert took_s < 2.0, f"took {took_s:.2f} s (3 samples at 20 Hz: about 0.15 s)"
    finally:
        client.close()
        server.close()
        b.close()
        a.close()


def test_a_new_reference_instance_resets_the_estimate(endpoint: str) -> None:
    a, b = _session(listen=endpoint), _session(connect=endpoint)
    local = RigClock()
    client = ClockClient(b, "clocktest", clock=local, period_s=0.05)
    ref1 = RigClock(mono_ns=lambda: time.monotonic_ns() + 100 * S)
    server = ClockServer(a, "clocktest", clock=ref1)
    try:
        assert _wait(lambda: client.exchange() is not None, 5.0)
        first = client._instance
        server.close()
        ref2 = RigClock(mono_ns=lambda: time.monotonic_ns() - 100 * S)
        server = ClockServer(a, "clocktest", clock=ref2)
        time.sleep(0.2)
        assert client.exchange() is None  # the old instance spoke less than 1 s ago: not yet taken
        time.sleep(1.1)
        assert _wait(lambda: client.exchange() is not None, 5.0)
        assert client._instance != first and client._instance == server.instance
        assert abs(local.now_ns() - ref2.now_ns()) < 20 * MS
        assert client.estimator.steps == 0  # a reset, not a step
    finally:
        server.close()
        b.close()
        a.close()


def test_clock_messages_skip_the_future_check_and_others_use_rig_time() -> None:
    far = time.time_ns() + 10 * S
    reply = wire.ClockReply(seq=1, stamp_ns=far, receive_ns=far, transmit_ns=far)
    assert wire.WireDecoder(wire.ClockReply).decode(wire.encode(reply)).transmit_ns == far
    status = wire.WireDecoder(wire.SimWorldState)
    msg = wire.SimWorldState(
        seq=1,
        stamp_ns=far,
        arm="a",
        q_rad=[0.0],
        dq_rad_s=[0.0],
        contact_torque_n_m=[0.0],
        external_torque_n_m=[0.0],
        sim_time_s=0.0,
    )
    with pytest.raises(wire.RejectedMessage, match="future"):
        status.decode(wire.encode(msg))
    saved = rig_clock.CLOCK
    try:  # a process whose rig clock is 10 s ahead of its wall clock takes it
        rig_clock.CLOCK = RigClock()
        rig_clock.CLOCK.set_estimate(ClockSample(time.time_ns() + 10 * S - time.monotonic_ns(), MS, 0))
        assert status.decode(wire.encode(msg)).stamp_ns == far
    finally:
        rig_clock.CLOCK = saved
    with pytest.raises(wire.RejectedMessage, match="transmit_ns"):
        bad = {**msgspec.to_builtins(reply), "transmit_ns": far - 1}
        wire.WireDecoder(wire.ClockReply).decode(msgspec.msgpack.encode(bad))
