"""The loop-rate limiter: fixed grid, no catch-up bursts, slack and overruns exposed."""

import time

from agents.rate import RateLimiter


def test_late_ticks_are_dropped_not_burst():
    r = RateLimiter(200.0)
    r.sleep()
    time.sleep(0.03)  # miss about 6 ticks
    r.sleep()
    assert r.overruns >= 1 and r.dropped_ticks >= 4 and r.slack_s < 0
    t0 = time.perf_counter()
    r.sleep()  # the next tick is a full period away again, not immediate
    assert time.perf_counter() - t0 > 0.001


def test_achieved_rate_is_measured():
    r = RateLimiter(500.0)
    for _ in range(50):
        r.sleep()
    assert 100.0 < r.achieved_hz < 600.0


def test_warns_when_late():
    said = []
    r = RateLimiter(1000.0, warn=said.append)
    r.sleep()
    time.sleep(0.01)
    r.sleep()
    assert said and "late by" in said[0]


def test_a_wake_ticks_early_but_not_sooner_than_half_a_period():
    import threading

    from agents.rate import EARLIEST_FRACTION

    r = RateLimiter(50.0)  # 20 ms period
    wake = threading.Event()
    r.sleep()
    wake.set()  # already there when the loop comes to sleep: tick at the earliest allowed moment
    t0 = r._stamps[-1]
    assert r.sleep(wake) is True
    waited = r._stamps[-1] - t0
    assert EARLIEST_FRACTION * 0.020 - 0.001 <= waited < 0.018, waited
    # Not set: the grid's fallback deadline, later than a plain period after a woken tick.
    wake.clear()
    t1 = time.perf_counter()
    assert r.sleep(wake) is False
    assert time.perf_counter() - t1 > 0.020


def test_a_wake_during_the_wait_ends_it():
    import threading

    r = RateLimiter(10.0)  # 100 ms period
    r.sleep()
    wake = threading.Event()
    threading.Timer(0.07, wake.set).start()
    t0 = time.perf_counter()
    assert r.sleep(wake) is True
    assert 0.06 < time.perf_counter() - t0 < 0.095
