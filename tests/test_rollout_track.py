"""server/control/policy.py: a policy's targets made into a follower path (pure logic, no rig)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.config import load_rig
from server.control.policy import Approach, FollowerLimits, PolicySettings, PolicyTrack, TakeoverDetector

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


RIG = load_rig(CONFIGS / "xm430_pair.toml")
LIM = FollowerLimits.of(RIG.arm("follower"))
KOCH = FollowerLimits.of(load_rig(CONFIGS / "koch.toml").arm("follower"))


def run_track(track: PolicyTrack, targets, policy_hz: float, tick_hz: float, t_end: float, q0):
    """Offer ``targets(t)`` at policy_hz and sample the goal at tick_hz; (times, goals) of the samples."""
    q = np.asarray(q0, dtype=float)
    next_action, t, dt = 0.0, 0.0, 1.0 / tick_hz
    times, goals = [], []
    while t < t_end:
        if t >= next_action - 1e-12:
            assert track.offer(targets(t), policy_hz, t, q) == ""
            next_action += 1.0 / policy_hz
        g, why = track.goal(t)
        assert g is not None, why
        q = g
        times.append(t)
        goals.append(g.copy())
        t += dt
    return np.array(times), np.array(goals)


def test_targets_become_a_path_without_steps_one_period_late() -> None:
    track = PolicyTrack(LIM, PolicySettings())
    sine = lambda t: [0.4 * np.sin(2 * np.pi * 0.5 * t)]  # noqa: E731
    times, goals = run_track(track, sine, 10.0, 250.0, 4.0, [0.0])
    steps = np.abs(np.diff(goals[:, 0]))
    peak_per_tick = 0.4 * 2 * np.pi * 0.5 / 250.0
    # A zero-order hold at 10 Hz would step 0.126 rad at once; the path moves at most the policy's speed.
    assert steps.max() < 1.5 * peak_per_tick, steps.max()
    # One period (0.1 s) late, up to the chord's error.
    late = np.array([sine(t - 0.1)[0] for t in times[50:]])
    assert np.max(np.abs(goals[50:, 0] - late)) < 0.01


def test_jittered_arrivals_bend_the_path_but_never_step() -> None:
    rng = np.random.default_rng(1)
    track = PolicyTrack(LIM, PolicySettings())
    t, q, goals = 0.0, np.zeros(1), []
    next_action = 0.0
    while t < 3.0:
        if t >= next_action:
            track.offer([0.5 * np.sin(t)], 0.0, t, q)  # no rate given: estimated from the arrivals
            next_action = t + rng.uniform(0.02, 0.08)
        g, _ = track.goal(t)
        assert g is not None
        goals.append(g[0])
        q = g
        t += 0.004
    assert np.max(np.abs(np.diff(goals))) < 0.5 * 0.004 * 3  # the sine's speed is at most 0.5 rad/s


def test_policy_deadman_holds_and_the_next_action_starts_over() -> None:
    track = PolicyTrack(LIM, PolicySettings(timeout_s=0.2))
    assert track.offer([0.1], 30.0, 0.0, np.zeros(1)) == ""
    assert track.goal(0.1)[0] is not None
    goal, why = track.goal(0.21)
    assert goal is None and "policy deadman" in why
    assert "deadman" in track.describe(0.21)
    # After the deadman a target far from the follower goes through the start-pose guard again.
    assert track.offer([1.0], 30.0, 0.5, np.array([0.1])) == ""
    assert "ramping" in track.describe(0.5)


def test_waiting_for_the_first_action_holds() -> None:
    track = PolicyTrack(LIM, PolicySettings())
    goal, why = track.goal(0.0)
    assert goal is None and "first action" in why


def test_a_far_first_target_ramps_at_the_followers_ramp_speed() -> None:
    track = PolicyTrack(LIM, PolicySettings())
    target = -1.0  # 1 rad from the follower at 0: beyond start_tolerance, within max_ramp_rad (1.5)
    times, goals = run_track(track, lambda t: [target], 30.0, 250.0, 3.0, [0.0])
    speed = np.abs(np.diff(goals[:, 0])) * 250.0
    assert speed.max() <= LIM.ramp_speed_rad_s * 1.001
    assert abs(goals[-1, 0] - target) < 1e-9  # and it arrived (1 rad at 0.5 rad/s: 2 s)
    first_at = times[np.argmax(np.abs(goals[:, 0] - target) <= 1e-9)]
    assert first_at == pytest.approx(abs(target) / LIM.ramp_speed_rad_s, abs=0.05)


@pytest.mark.parametrize(
    ("target", "words"),
    [([1.6], "farther than max_ramp_rad"), ([2.6], "outside the follower's joint limits")],
)
def test_a_first_target_beyond_the_guard_is_refused(target, words) -> None:
    track = PolicyTrack(LIM, PolicySettings())
    assert track.offer(target, 30.0, 0.0, np.zeros(1)) == "start_refused"
    goal, why = track.goal(0.01)
    assert goal is None and words in why and "joint1" in why
    # A target near the follower clears the refusal.
    assert track.offer([0.05], 30.0, 0.1, np.zeros(1)) == ""
    assert track.goal(0.11)[0] is not None


def test_goals_stay_within_limits_and_speed() -> None:
    track = PolicyTrack(LIM, PolicySettings())
    track.offer([2.4], 30.0, 0.0, np.array([2.4]))
    track.goal(0.0)
    track.offer([-2.4], 1000.0, 0.004, np.array([2.4]))  # a policy that jumps mid-run
    g, _ = track.goal(0.008)
    assert g is not None and abs(g[0] - 2.4) <= LIM.max_speed_rad_s * 0.008 + 1e-9
    track2 = PolicyTrack(KOCH, PolicySettings())
    q = np.clip(np.zeros(KOCH.min_rad.size), KOCH.min_rad, KOCH.max_rad)
    assert track2.offer(q.tolist(), 30.0, 0.0, q) == ""
    g2, _ = track2.goal(0.01)
    assert g2 is not None and np.all(g2 >= KOCH.min_rad) and np.all(g2 <= KOCH.max_rad)


def test_unusable_targets_are_refused() -> None:
    track = PolicyTrack(LIM, PolicySettings())
    assert track.offer([float("nan")], 30.0, 0.0, np.zeros(1)) == "unusable"
    assert track.offer([0.0, 0.0], 30.0, 0.0, np.zeros(1)) == "unusable"
    assert track.goal(0.0)[0] is None


def test_approach_catches_a_moving_target() -> None:
    a = Approach(np.zeros(1), 0.5, 0.0)
    t, out = 0.0, None
    while not a.done and t < 5.0:
        t += 0.004
        out = a.step(np.array([0.3 + 0.05 * t]), t)
    assert a.done and out is not None and t < 1.5


def test_settings_are_checked() -> None:
    with pytest.raises(ValueError):
        PolicySettings(timeout_s=0.0)
    with pytest.raises(ValueError):
        PolicySettings(leader_current_fraction=1.5)


def test_takeover_needs_the_current_above_its_threshold_for_the_hold_time() -> None:
    det = TakeoverDetector(0.9, 0.1, ["shoulder", "elbow"])
    limit = np.array([0.25, 0.0])  # 90 %: 0.225 A on the shoulder; a zero limit: off
    assert det.check(np.array([0.3, 5.0]), limit, 0.0) == ""  # above, but not yet for 0.1 s
    assert det.check(np.array([0.2, 5.0]), limit, 0.05) == ""  # dropped below: starts over
    assert det.check(np.array([-0.3, 0.0]), limit, 0.06) == ""
    assert det.check(np.array([-0.3, 0.0]), limit, 0.15) == ""
    why = det.check(np.array([-0.3, 0.0]), limit, 0.17)
    assert "shoulder" in why and "0.30 A above 0.23 A (90% of the mirror's 0.25 A limit)" in why, why
    det.reset()
    det.threshold_a = np.array([0.5, 0.0])  # a ControlRequest's: absolute, per joint
    assert all(det.check(np.array([0.45, 9.0]), limit, t) == "" for t in np.arange(0.0, 1.0, 0.01))
    assert det.check(np.array([0.6, 9.0]), limit, 1.0) == ""
    assert "0.60 A above 0.50 A," in det.check(np.array([0.6, 9.0]), limit, 1.2)


def test_takeover_needs_the_leader_away_from_the_follower_too() -> None:
    det = TakeoverDetector(0.9, 0.1, ["pan"], gap_rad=0.1)
    limit = np.array([0.12])
    # A leader that starts away from the follower and works to get there: not armed yet.
    assert all(det.check(np.array([0.5]), limit, t, np.array([0.3])) == "" for t in np.arange(0.0, 1.0, 0.01))
    assert not det.armed
    # ... nor while it swings through the follower's pose and past it (overshoot).
    assert det.check(np.array([0.5]), limit, 1.0, np.array([0.05])) == ""
    assert all(det.check(np.array([0.5]), limit, t, np.array([-0.15])) == "" for t in np.arange(1.01, 1.5, 0.01))
    assert not det.armed
    # A light leader working hard to keep up with the follower, close to it: no takeover.
    assert all(det.check(np.array([0.15]), limit, t, np.array([0.05])) == "" for t in np.arange(1.5, 2.5, 0.01))
    assert det.armed
    # Held 0.2 rad away by a hand: a takeover after 0.1 s.
    assert det.check(np.array([0.15]), limit, 3.0, np.array([0.2])) == ""
    assert "pan" in det.check(np.array([0.15]), limit, 3.11, np.array([-0.2]))
    # After a reset (a hold, a switch) it must settle close to the follower again first.
    det.reset()
    assert all(det.check(np.array([0.15]), limit, t, np.array([0.2])) == "" for t in np.arange(4.0, 5.0, 0.01))


def test_a_leader_lighter_than_its_model_is_no_takeover() -> None:
    """An emulated Koch leader has no gravity, its URDF says 0.4 A on the shoulder: a current far
    below the model's is what a free leader draws, not a hand (it tripped CI's rollout test)."""
    det = TakeoverDetector(0.9, 0.1, ["shoulder_lift"], gap_rad=0.1)
    limit = np.array([0.27 + 0.42])
    assert all(det.check(np.array([0.0]), limit, t, np.array([0.0])) == "" for t in np.arange(0.0, 0.5, 0.01))
    assert det.armed
    assert all(det.check(np.array([0.05]), limit, t, np.array([0.15])) == "" for t in np.arange(0.5, 1.5, 0.01))
