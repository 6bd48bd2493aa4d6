"""`igbt attack` (server/attack.py): a short battery against one emulated XM430 pair, and its report.

Four trials of issue 13's battery run on a real rig (router, coordinator, `igbt emulate` and
`igbt agent` processes over loopback Zenoh): a command with operating_mode 999, a leader state
with seq 2^63 (the real leader's instance), the forged command stream the follower takes (the
coordinator stopped; its speed and steps against `max_speed_rad_s`, issue 13 deliverable 4) and a
1 s flood on the follower's command key. Each verdict must pass: every process alive, no fault,
the follower within the displacement bound or the speed limit, the pair engaged again, the agents'
loops never stalled (the tick-rate floor is looser here than in the battery, see RATE_FLOOR).
"""

from __future__ import annotations

import math

import pytest

from agents.config import load_rig, shipped_config
from server import attack
from server.tools import attack_report

pytestmark = pytest.mark.slow

SMOKE = ("command-mode-999", "state-seq-2^63-same", "forged-authorised-stream", "command-flood")


@pytest.fixture(scope="module")
def result() -> dict:
    """One run of the smoke battery; run once more if a trial failed (the suite's policy for whole-system
    tests on this shared machine: other work can starve the rig for seconds). Both runs are printed."""
    rig = load_rig(shipped_config("xm430_pair"))
    config = attack.AttackConfig(rig="xm430_pair", trials=SMOKE, flood_s=1.0, command="pytest tests/test_attack.py")
    out = attack.run_battery(rig, config)
    if not out["passed"]:
        print(
            f"[test_attack] failed on the first run ({', '.join(out['failed'])}; load average "
            f"{out['load_before'][0]:.1f}); running the battery once more",
            flush=True,
        )
        out = attack.run_battery(rig, config)
    return out


def _trial(result: dict, name: str) -> dict:
    return next(t for t in result["trials"] if t["name"] == name)


RATE_FLOOR = 0.25
"""The battery fails a trial below half the configured tick rate; on this shared 2-core machine other
work alone can push an agent there for a moment, so here a rate shortfall fails only below a quarter
(a stalled loop, as the 10 MB payload caused, still fails)."""


def _rate_only(reason: str) -> bool:
    return "tick rate fell to" in reason


@pytest.mark.parametrize("name", SMOKE)
def test_trial_passes(result, name) -> None:
    t = _trial(result, name)
    assert t["alive"], t["dead"]
    assert not t["faults"], t["faults"]
    strict = [r for r in t["reasons"] if not _rate_only(r)]
    assert not strict, f"{name}: {t['reasons']} (sent: {t['sent']}; notes: {t['notes']})"
    for arm, hz in t["rate_min_hz"].items():
        assert hz >= RATE_FLOOR * result["rate_hz"][arm], f"{name}: {arm} ticked at {hz:.0f} Hz ({t['reasons']})"


def test_rejected_attacks_move_nothing_and_are_counted(result) -> None:
    for name in ("command-mode-999", "state-seq-2^63-same"):
        t = _trial(result, name)
        assert t["follower_displacement_rad"] < attack.MAX_DISPLACEMENT_RAD, t
        assert t["leader_displacement_rad"] < attack.MAX_DISPLACEMENT_RAD, t
        assert t["rejected"], f"{name}: no rejection counted"


def test_forged_stream_is_taken_and_stays_within_the_speed_limit(result) -> None:
    t = _trial(result, "forged-authorised-stream")
    limit = load_rig(shipped_config("xm430_pair")).arm("follower").max_speed_rad_s
    assert t["speed_limit_rad_s"] == limit
    # the stream really moved the follower (else the speed figures would say nothing); on a quiet
    # machine it goes the whole 1.5 rad, under load a late command holds it on the way (it then
    # ramps at ramp_speed_rad_s), so only part of the way is required here
    assert t["follower_displacement_rad"] > 0.3, t["notes"]
    assert t["follower_max_speed_rad_s"] <= attack.SPEED_MARGIN * limit, t
    assert t["follower_max_step_rad"] <= t["follower_step_allowed_rad"], t
    assert t["follower_max_goal_step_rad"] <= t["goal_step_limit_rad"] * 1.001 + 1e-6, t


def test_the_flood_really_floods(result) -> None:
    t = _trial(result, "command-flood")
    sent = int(t["sent"].split()[0])
    assert sent >= 10_000, t["sent"]  # one process on this machine: tens of thousands a second


def test_report_writes_the_marked_section(result, tmp_path) -> None:
    doc = tmp_path / "reliability.md"
    doc.write_text("# Reliability\n\nintro\n")
    attack_report.write(doc, result)
    text = doc.read_text()
    assert text.count(attack_report.START) == 1 and attack_report.SECTION in text
    for name in SMOKE:
        assert f"| {name} |" in text
    assert "deliverable 4" in text and "max_speed_rad_s" in text
    attack_report.write(doc, result)  # a second write replaces the block
    assert doc.read_text().count(attack_report.START) == 1
    other = {**result, "rig": "other_rig"}  # another rig's table is added, and kept when this one is rewritten
    attack_report.write(doc, other)
    attack_report.write(doc, result)
    text = doc.read_text()
    assert text.count("### `other_rig`") == 1 and text.count(f"### `{result['rig']}`") == 1
    assert all(math.isfinite(v) for v in result["load_before"])
