"""Recordings that tell their quality (issue 18 part 5), the pure parts: the verdict on an episode's
stale, late and faulted counts, the Recording panel's banner and the tab title from a RecorderStatus,
the sampler's fault text, and `igbt record --max-stale-fraction` at parse time."""

from __future__ import annotations

import time

import pytest

from agents import messages as wire
from agents.config import load_rig, shipped_config
from server.recording.quality import EpisodeQuality
from server.recording.record_cli import progress_line
from server.recording.sampler import FAULT_TEXT_CHARS, fault_text
from server.ui.recording import banner_text, title_suffix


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
        "frames": 400,
        "fps": 50.0,
    }
    return wire.RecorderStatus(**{**base, **kw})


def test_an_episode_above_the_stale_threshold_or_with_a_fault_is_flagged_and_says_why():
    q = EpisodeQuality(frames=897, stale=711, late=6)
    assert q.flagged and q.too_stale
    assert q.summary() == "711 of 897 frames stale (79%, above 5%); 6 late frames filled"
    meta = q.metadata()
    assert meta["flagged"] and meta["stale_frames"] == 711 and meta["late_frames"] == 6 and meta["fault_frames"] == 0
    assert meta["stale_fraction"] == pytest.approx(711 / 897, abs=1e-4)

    at_limit = EpisodeQuality(frames=100, stale=5, max_stale_fraction=0.05)
    assert not at_limit.flagged and at_limit.summary() == "5 stale frames (5%, within 5%)"
    assert EpisodeQuality(frames=100, stale=6, max_stale_fraction=0.05).flagged
    assert not EpisodeQuality(frames=100, stale=100, max_stale_fraction=1.0).flagged
    assert EpisodeQuality(frames=100, stale=1, max_stale_fraction=0.0).flagged

    faulted = EpisodeQuality(frames=100, faulted=3, fault="follower: overload")
    assert faulted.flagged and faulted.reasons() == ["3 frames during a fault (follower: overload)"]
    clean = EpisodeQuality(frames=100)
    assert not clean.flagged and clean.summary() == "" and clean.reasons() == []


def test_the_fault_text_is_the_first_arm_s_latched_fault_on_one_short_line():
    rig = load_rig(shipped_config("xm430_pair"))

    def state(arm: str, fault: str = "") -> wire.ArmState:
        n = rig.arm(arm).n_joints
        return wire.ArmState(
            seq=1,
            stamp_ns=time.time_ns(),
            arm=arm,
            q_rad=[0.0] * n,
            dq_rad_s=[0.0] * n,
            current_a=[0.0] * n,
            hardware_error=[0] * n,
            servo=["position"] * n,
            torque_on=[True] * n,
            goal_position_rad=[0.0] * n,
            goal_current_a=[0.0] * n,
            fault=fault,
        )

    states = {"leader": state("leader"), "follower": state("follower", "bus lost")}
    assert fault_text(states) == "follower: bus lost"
    assert fault_text({"leader": state("leader")}) == ""
    long = fault_text({"follower": state("follower", "bus lost: " + "x" * 5000 + "\nsecond line")})
    assert long.startswith("follower: bus lost: x") and long.endswith("…") and len(long) == FAULT_TEXT_CHARS


def test_the_panel_shows_the_live_counts_and_warns_before_a_flagged_episode_is_saved():
    fine = banner_text(_status(stale_frames=8, late_frames=3, fault_frames=0), load_rig(shipped_config("xm430_pair")))
    assert "stale 8 (2% of 5% allowed) · late 3 · faulted 0" in fine and "not success" not in fine
    flagged = banner_text(
        _status(stale_frames=300, quality="300 of 400 frames stale (75%, above 5%)"),
        load_rig(shipped_config("xm430_pair")),
    )
    assert "will be saved as not success:** 300 of 400 frames stale" in flagged
    saved = banner_text(
        _status(phase="resetting", message="saved episode 2: 400 frames, NOT success: 300 of 400 frames stale"),
        load_rig(shipped_config("xm430_pair")),
    )
    assert "⚠️ **saved episode 2" in saved and "stale 300" not in saved  # no live counts between episodes
    line = progress_line(_status(stale_frames=300, fault_frames=2, quality="2 frames during a fault"))
    assert "(300 stale) (2 faulted) NOT SUCCESS: 2 frames during a fault" in line


def test_the_title_suffix_says_rec_only_while_recording():
    assert title_suffix(_status()) == " · ● REC 2 8s"
    assert title_suffix(_status(phase="resetting")) == "" and title_suffix(None) == ""


@pytest.mark.parametrize("value", ["1.5", "-0.1", "nan", "lots"])
def test_a_bad_max_stale_fraction_is_refused_at_parse_time_in_one_line(value, capsys):
    from server import cli

    argv = ["record", "--config", "xm430_pair", "--dataset", "/tmp/x", "--task", "t", "--max-stale-fraction", value]
    with pytest.raises(SystemExit) as exit_info:
        cli.build_parser(argv).parse_args(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--max-stale-fraction" in err[0] and repr(value) in err[0], err


def test_the_max_stale_fraction_reaches_the_options(monkeypatch):
    from server import cli
    from server.recording import record_cli

    argv = ["record", "--config", "xm430_pair", "--dataset", "/tmp/x", "--task", "t"]
    assert cli.build_parser(argv).parse_args(argv).max_stale_fraction == 0.05
    args = cli.build_parser(argv).parse_args([*argv, "--max-stale-fraction", "0.2"])
    seen: list = []
    monkeypatch.setattr(record_cli, "main", lambda opts: seen.append(opts) or 0)
    assert record_cli.run(args) == 0
    assert seen[0].max_stale_fraction == 0.2


def test_the_replay_info_shows_the_stored_counts_and_why_the_episode_was_flagged():
    from server.recording.replay_model import EpisodeInfo, quality_text

    flagged = quality_text(EpisodeQuality(frames=897, stale=711, late=6).metadata())
    assert flagged.startswith("711 stale (79%), 6 late, 0 faulted · **flagged**: 711 of 897 frames stale")
    assert quality_text(EpisodeQuality(frames=100, stale=1).metadata()) == "1 stale (1%), 0 late, 0 faulted"
    assert quality_text(None) == "" and quality_text({"stale_frames": "x"}) == ""  # older or odd episodes
    info = EpisodeInfo(index=0, task="t", success=False, mode="igbt", length=897, fps=30, duration_s=29.9)
    assert "frames:" not in info.markdown()
    shown = EpisodeInfo(**{**info.__dict__, "quality": flagged}).markdown()
    assert "success: **no**" in shown and "frames: 711 stale (79%)" in shown
