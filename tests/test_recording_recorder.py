"""The Recorder in-process on a real Zenoh session (one peer on loopback; a thread stands in for the
agents and the coordinator, publishing their messages): write errors stop it cleanly, stale arms
are counted, a stop request saves the episode in progress, and an episode with too many stale frames
or a fault in it is saved as not success with the counts in the save message and the status."""

from __future__ import annotations

import errno
import threading

import pytest
from fake_agents import FakeAgents

from agents.config import load_rig, shipped_config
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import wait_for
from server.recording.dataset import DatasetError, DatasetWriter, open_dataset
from server.recording.features import rig_layout
from server.recording.recorder import Recorder, SessionPlan

FPS = 50


@pytest.fixture
def setup(tmp_path):
    rig = load_rig(shipped_config("xm430_pair"))
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    fake = FakeAgents(session, rig, q=lambda t: 0.1 * t, status=True)
    layout = rig_layout(rig, camera_shapes={})
    writer = DatasetWriter.create(tmp_path / "ds", repo_id="local/t", fps=FPS, features=layout.features)
    yield rig, session, fake, layout, writer, tmp_path / "ds"
    fake.close()
    session.close()


def _run(recorder: Recorder) -> tuple[threading.Thread, threading.Event, list]:
    stop, result = threading.Event(), []
    t = threading.Thread(target=lambda: result.append(recorder.run(stop)), daemon=True)
    t.start()
    return t, stop, result


def test_a_write_error_mid_episode_stops_cleanly_and_keeps_the_saved_episodes(setup):
    rig, session, _fake, layout, writer, root = setup
    rec = Recorder(
        rig, session, writer, layout, {}, SessionPlan(task="t", episode_time_s=0.4, reset_time_s=0.1), fps=FPS
    )
    real_add = writer.add_frame

    def add_frame(frame, timestamp_s):
        if writer.num_episodes >= 1 and timestamp_s > 0.2:  # the second episode hits a full disk
            raise DatasetError(f"no space left on the device ({errno.ENOSPC}); free some space")
        real_add(frame, timestamp_s=timestamp_s)

    writer.add_frame = add_frame
    t, _stop, result = _run(rec)
    t.join(20)
    assert result == [1], "the recorder should end with an error"
    assert rec.phase == "error" and "no space left" in rec.message and "intact" in rec.message
    ds = open_dataset(root)
    assert ds.num_episodes == 1 and 18 <= ds.num_frames <= 25


def test_frames_taken_while_an_arm_is_silent_are_counted_as_stale(setup):
    rig, session, fake, layout, writer, root = setup
    rec = Recorder(rig, session, writer, layout, {}, SessionPlan(task="t", episodes=1, episode_time_s=1.0), fps=FPS)
    t, _stop, result = _run(rec)
    assert wait_for(lambda: rec.phase == "recording" and rec.sampler.clock and rec.sampler.clock.next_k > 10, 10)
    fake.silent.add("follower")
    t.join(20)
    assert result == [0]
    ep = open_dataset(root).episodes[0]
    assert "stale" in ep["notes"], ep


def test_a_stop_request_saves_the_episode_in_progress(setup):
    rig, session, _fake, layout, writer, root = setup
    rec = Recorder(rig, session, writer, layout, {}, SessionPlan(task="t", episode_time_s=0), fps=FPS)
    t, stop, result = _run(rec)
    assert wait_for(lambda: rec.sampler.clock is not None and rec.sampler.clock.next_k > 20, 10)
    stop.set()
    t.join(20)
    assert result == [0]
    ds = open_dataset(root)
    assert ds.num_episodes == 1 and ds.num_frames > 20
    # Positions ramp at 0.1 rad/s: the recorded state follows the published one on the grid.
    fr = ds.frames(0)
    q = fr["observation.state"].reshape(-1)
    assert q[-1] > q[0]


def _record_until(rec: Recorder, fake, arm: str, *, fault: str = "", frames: int = 60):
    """Record one episode (no time limit) in which ``arm`` goes silent (or reports ``fault``) after
    10 frames; stop it once ``frames`` frames are stale (or faulted). The statuses published."""
    statuses: list = []
    rec.on_status = statuses.append
    t, _stop, result = _run(rec)
    assert wait_for(lambda: rec.phase == "recording" and (c := rec.sampler.clock) is not None and c.next_k > 10, 10)
    if fault:
        fake.faults[arm] = fault
    else:
        fake.silent.add(arm)
    counted = (lambda c: c.faulted) if fault else (lambda c: c.stale)
    assert wait_for(lambda: (c := rec.sampler.clock) is not None and counted(c) >= frames, 20)
    rec.publish()  # one status with the counts, whatever the status period
    rec.actions.put("stop")
    assert wait_for(lambda: rec.phase == "idle" and bool(rec.saved), 20), rec.message
    rec.actions.put("quit")
    t.join(20)
    assert result == [0]
    return statuses


def test_an_episode_mostly_stale_is_saved_as_not_success_and_the_save_message_gives_the_counts(setup):
    rig, session, fake, layout, writer, root = setup
    plan = SessionPlan(task="t", episode_time_s=0, start_idle=False)
    rec = Recorder(rig, session, writer, layout, {}, plan, fps=FPS)
    statuses = _record_until(rec, fake, "follower")
    ep = open_dataset(root).episodes[0]
    frames, stale = rec.frames, rec.stale
    assert stale >= 60 and stale / frames > 0.05
    assert not ep["success"], ep
    assert f"{stale} of {frames} frames stale" in rec.message and "NOT success" in rec.message, rec.message
    quality = ep["metadata"]["quality"]
    assert quality["flagged"] and quality["stale_frames"] == stale and quality["frames"] == frames
    assert quality["max_stale_fraction"] == 0.05 and "stale" in quality["reasons"][0]
    live = [s for s in statuses if s.phase == "recording" and s.stale_frames >= 60]
    assert live, "no status of the episode in progress carried the stale count"
    assert "stale" in live[-1].quality and live[-1].max_stale_fraction == 0.05
    assert live[-1].success, "the operator did not mark it failed: success stays the operator's mark"


def test_the_stale_threshold_is_honoured(setup):
    rig, session, fake, layout, writer, root = setup
    plan = SessionPlan(task="t", episode_time_s=0, max_stale_fraction=1.0)
    rec = Recorder(rig, session, writer, layout, {}, plan, fps=FPS)
    statuses = _record_until(rec, fake, "follower", frames=30)
    ep = open_dataset(root).episodes[0]
    assert ep["success"], ep
    assert "success" in rec.message and "NOT" not in rec.message and "stale frames" in rec.message, rec.message
    assert all(not s.quality for s in statuses), [s.quality for s in statuses if s.quality]
    assert any(s.stale_frames >= 30 and s.max_stale_fraction == 1.0 for s in statuses)


def test_an_episode_with_a_fault_in_it_is_saved_as_not_success(setup):
    rig, session, fake, layout, writer, root = setup
    plan = SessionPlan(task="t", episode_time_s=0, max_stale_fraction=1.0)
    rec = Recorder(rig, session, writer, layout, {}, plan, fps=FPS)
    statuses = _record_until(rec, fake, "follower", fault="hardware error: overload (id 1)", frames=5)
    ep = open_dataset(root).episodes[0]
    assert not ep["success"], ep
    assert "frames during a fault (follower: hardware error: overload (id 1))" in rec.message, rec.message
    assert "fault" in ep["notes"]
    live = [s for s in statuses if s.phase == "recording" and s.fault_frames >= 5]
    assert live and "fault" in live[-1].quality
