"""Pure parts of the recorder: key decoding, the progress line, the episode grid, the frame layout."""

from __future__ import annotations

import time

import numpy as np
import pytest

from agents import messages as wire
from agents.config import load_rig, shipped_config
from server.recording.features import rig_layout
from server.recording.keys import decode_keys
from server.recording.record_cli import progress_line
from server.recording.sampler import EpisodeClock


def test_arrow_keys_and_letters_decode_to_actions():
    assert decode_keys("\x1b[C") == ["next"]
    assert decode_keys("\x1b[Dn f") == ["discard", "next", "record", "mark_failed"]
    assert decode_keys("\x1b") == ["quit"]
    assert decode_keys("xyz\x1b[A") == []  # unknown keys and the up arrow do nothing


def test_the_episode_grid_counts_due_frames_without_gaps():
    c = EpisodeClock(t0_s=10.0, fps=50, episode=1)
    assert c.due(10.0) == 1  # frame 0 at t0
    c.next_k = 1
    assert c.due(10.019) == 0
    assert c.due(10.1) == 5  # frames 1..5 (a late sampler fills them all)


def _status(**kw) -> wire.RecorderStatus:
    base = {
        "seq": 1,
        "stamp_ns": time.time_ns(),
        "rig": "r",
        "dataset": "/d",
        "task": "t",
        "phase": "recording",
        "episode_index": 2,
        "episodes_saved": 2,
        "episodes_total": 2,
        "episodes_target": 5,
        "elapsed_s": 7.5,
        "phase_time_s": 30.0,
        "frames": 375,
        "fps": 50.0,
    }
    return wire.RecorderStatus(**{**base, **kw})


def test_progress_line_shows_phase_counter_bar_and_frames():
    line = progress_line(_status(), width=20)
    assert line.startswith("RECORDING episode 2 (saved 2/5)")
    assert "[#####               ]" in line and "7.5/30 s" in line and "375 frames" in line
    assert "FAILED" in progress_line(_status(success=False))
    assert "/" not in progress_line(_status(episodes_target=0, phase="idle", phase_time_s=0.0)).split(")")[0]


def test_bimanual_layout_prefixes_joint_names_and_fills_each_pairs_slice():
    rig = load_rig(shipped_config("aloha"))
    lay = rig_layout(rig, camera_shapes={})
    names = lay.features["observation.state"].names
    assert names[0] == "left_waist" and names[7] == "right_waist" and len(names) == 14
    states = {}
    for k, arm in enumerate(rig.arms):
        n = rig.arm(arm).n_joints
        states[arm] = wire.ArmState(
            seq=1,
            stamp_ns=time.time_ns(),
            arm=arm,
            q_rad=[k + 0.1] * n,
            dq_rad_s=[0.0] * n,
            current_a=[k * 0.01] * n,
            hardware_error=[0] * n,
            servo=["position"] * n,
            torque_on=[True] * n,
            goal_position_rad=[k + 0.2] * n,
            goal_current_a=[0.0] * n,
        )
    frame = lay.frame(states, None)
    left_f = list(rig.arms).index("left_follower")
    right_l = list(rig.arms).index("right_leader")
    assert frame["observation.state"][:7] == pytest.approx([left_f + 0.1] * 7)
    assert frame["action"][:7] == pytest.approx([left_f + 0.2] * 7)
    assert frame["observation.leader.state"][7:] == pytest.approx([right_l + 0.1] * 7)
    assert frame["observation.state"].dtype == np.float32
    with pytest.raises(KeyError, match="left_leader"):
        lay.frame({a: s for a, s in states.items() if a != "left_leader"}, None)
