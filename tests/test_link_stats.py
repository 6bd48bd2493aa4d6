"""server/link_stats.py: loss from gaps in the states' numbers, holds per minute (pure logic)."""

from __future__ import annotations

import pytest

from server.link_stats import LinkStats


def test_no_gap_is_no_loss_and_every_tenth_missing_is_ten_percent():
    s = LinkStats(loss_window_s=2.0)
    for i in range(400):
        s.on_state("follower", 7, i, False, i * 0.004)
    assert s.loss("follower") == 0.0
    for i in range(400, 1000):
        if i % 10 != 3:
            s.on_state("follower", 7, i, False, i * 0.004)
    assert s.loss("follower") == pytest.approx(0.1, abs=0.01)
    assert s.loss("nobody") == 0.0


def test_a_restarted_agent_is_not_counted_as_a_burst_of_loss():
    s = LinkStats()
    for i in range(100):
        s.on_state("leader", 1, 5000 + i, False, i * 0.01)
    for i in range(50):
        s.on_state("leader", 2, i, False, 1.0 + i * 0.01)
    assert s.loss("leader") == 0.0


def test_holds_per_minute_count_each_start_of_a_hold():
    s = LinkStats(holds_window_s=60.0)
    t = 0.0
    for k in range(6):  # a 100 ms hold every 5 s for 30 s
        for i in range(500):
            t = k * 5.0 + i * 0.01
            s.on_state("follower", 1, k * 500 + i, i < 10, t)
    assert s.holds_per_min("follower", t) == pytest.approx(6 * 60.0 / t, rel=0.01)
    # a minute later with no hold, the old ones have left the window
    for i in range(7000):
        s.on_state("follower", 1, 3000 + i, False, t + i * 0.01)
    assert s.holds_per_min("follower", t + 70.0) == 0.0
