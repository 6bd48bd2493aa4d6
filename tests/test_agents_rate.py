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
