"""Delay-aware IGBT: the gate shaping and the safe envelope (server/control/delay_shaping.py)."""

from __future__ import annotations

import numpy as np
import pytest

from server.control.delay_shaping import (
    SAFE_ENVELOPE_MS,
    DelayAwareGate,
    LeaderShaping,
    envelope_verdict,
    safe_delay_ms,
    shape_gate,
    shaping_for,
)
from server.control.laws import ArmIntent, ControlMode


@pytest.mark.parametrize("rate", [250.0, 1000.0])
def test_identity_at_zero_delay(rate: float) -> None:
    s = shaping_for(ControlMode.IGBT, 0.0, rate)
    assert s.is_identity
    gate = np.array([0.3, 0.0, 1.2])
    assert np.array_equal(shape_gate(gate, s, np.array([5.0, 5.0, 5.0])), gate)


def test_monotone_in_delay() -> None:
    delays = [0, 1, 2, 5, 10, 20, 30, 50, 75, 100, 300]
    shapes = [shaping_for("igbt", d, 500.0) for d in delays]
    gains = [float(s.gate_gain) for s in shapes]
    taus = [float(s.gate_tau_s) for s in shapes]
    assert gains == sorted(gains) and taus == sorted(taus)
    assert gains[0] == 1.0 and taus[0] == 0.0 and gains[-1] > 1.0 and taus[-1] > 0.0
    assert float(shaping_for("igbt", 10, 500.0, return_delay_ms=30).gate_tau_s) == pytest.approx(
        float(shaping_for("igbt", 20, 500.0).gate_tau_s)
    )


@pytest.mark.parametrize("mode", [ControlMode.SPBT, ControlMode.FRBT])
def test_other_laws_are_not_shaped(mode: ControlMode) -> None:
    assert shaping_for(mode, 80.0, 1000.0).is_identity


@pytest.mark.parametrize("bad", [-1.0, float("inf"), 2000.0])
def test_bad_delays_are_refused(bad: float) -> None:
    with pytest.raises(ValueError, match="one_way_delay_ms"):
        shaping_for("igbt", bad, 1000.0)


def test_gate_filter_converges_to_the_scaled_gate() -> None:
    s = shaping_for("igbt", 50.0, 1000.0)
    gate = DelayAwareGate(1)
    cmd = ArmIntent("position", np.zeros(1), np.array([0.2]))
    first = gate.apply(cmd, s)
    assert first.goal_current_a[0] == pytest.approx(0.2 * float(s.gate_gain))
    gate.reset()
    gate.apply(ArmIntent("position", np.zeros(1), np.zeros(1)), s)
    for _ in range(5000):
        out = gate.apply(cmd, s)
    assert out.goal_current_a[0] == pytest.approx(0.2 * float(s.gate_gain), rel=1e-3)
    current = ArmIntent("current", np.zeros(1), np.array([-0.1]))
    assert gate.apply(current, s) is current and gate.memory_a is None


def test_gate_respects_the_leader_current_limit() -> None:
    gate = DelayAwareGate(2, leader_current_limit_a=np.array([0.1, 1.0]))
    out = gate.apply(ArmIntent("position", np.zeros(2), np.array([0.5, 0.5])), LeaderShaping(gate_gain=2.0))
    assert out.goal_current_a.tolist() == [0.1, 1.0]


def test_envelope_verdicts() -> None:
    assert envelope_verdict("spbt", 100.0, 1000.0).inside
    v = envelope_verdict("igbt", 60.0, 250.0)
    assert not v.inside and "delay compensation" in v.message and "60 ms" in v.message
    assert envelope_verdict("igbt", 60.0, 250.0, compensated=True).inside
    assert envelope_verdict("igbt", 50.0, 500.0).inside
    assert not envelope_verdict("igbt", 51.0, 500.0).inside
    assert not envelope_verdict("frbt", 0.0, 1000.0).inside
    assert not envelope_verdict("igbt", 0.0, 100.0, compensated=True).inside  # below the mapped rates
    assert safe_delay_ms("igbt", 750.0) == safe_delay_ms("igbt", 500.0)  # the lower rate's bound


def test_envelope_table_covers_every_law() -> None:
    assert {law for law, _ in SAFE_ENVELOPE_MS} == {m.value for m in ControlMode}
    assert all(v[1000.0] >= 50.0 for (law, da), v in SAFE_ENVELOPE_MS.items() if da)
