"""The lockstep hands-off check (server/tools/ff_check.py) on every shipped rig: with IGBT and the
gravity feedforward, the follower holds still at every pose and the gate stays small; without
the feedforward, a loaded pose sinks or the gate opens. Deterministic (manual clocks), so these
are correctness checks, not timing."""

from __future__ import annotations

import pytest

from agents.config import load_rig, shipped_config
from server.tools.ff_check import POSES, check_rig

pytestmark = pytest.mark.slow

HOLD_DRIFT_RAD = 0.003
GATE_SMALL_A = 0.08
"""Friction-sized: the followers' Coulomb friction carries part of the load the feedforward
subtracts (OpenMANIPULATOR-X: up to 0.05 A); contact gates are about 1 A."""


@pytest.mark.parametrize("rig_name", sorted(POSES))
def test_feedforward_holds_every_pose_with_a_small_gate(rig_name: str) -> None:
    results = check_rig(load_rig(shipped_config(rig_name)), POSES[rig_name], settle_s=1.0, measure_s=1.0)
    with_ff = [r for r in results if r.feedforward]
    for r in with_ff:
        assert r.drift_rad < HOLD_DRIFT_RAD, f"{rig_name} at {r.pose_rad}: drifted {r.drift_rad} rad with feedforward"
        assert max(r.gate_a) < GATE_SMALL_A, f"{rig_name} at {r.pose_rad}: gate {r.gate_a} A with feedforward"
    # Somewhere the feedforward matters: without it, some pose sinks or its gate opens.
    without = [r for r in results if not r.feedforward]
    assert any(r.drift_rad > 0.03 or max(r.gate_a) > 0.1 for r in without), (
        f"{rig_name}: without feedforward every pose holds with a small gate; the check shows nothing"
    )


def test_the_lockstep_check_is_deterministic() -> None:
    """Manual clocks: the same run gives the same figures. A Sync Write has no answer, so the
    emulator's advance() first waits until it has handled every packet already on the bus;
    before that, a sinking pose drifted 0.28-0.47 rad from one run to the next."""
    rig = load_rig(shipped_config("openmanipulator_x"))
    pose = [POSES["openmanipulator_x"][2]]  # sinks without feedforward: the most sensitive
    first = check_rig(rig, pose, settle_s=0.5, measure_s=1.0)
    again = check_rig(rig, pose, settle_s=0.5, measure_s=1.0)
    assert first == again
    assert next(r for r in first if not r.feedforward).drift_rad > 0.03
