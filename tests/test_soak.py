"""`igbt soak` (server/soak.py, server/soak_stats.py) and the timed freeze it injects.

The soak itself is a benchmark; here a short run checks that it completes, samples and
prints its table and verdict, and the verdict's arithmetic is checked on made-up samples.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import pytest

from agents import messages as wire
from agents.config import load_rig, shipped_config
from agents.sim.from_config import build_emulator
from agents.sim.serve_arm import ArmSideChannel
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import wait_for
from server.soak_stats import ArmWindow, Sample, format_verdict, minute_table, rss_slopes, verdict


def _sample(t_s: float, rss: dict[str, float], *, dead=(), faulted: int = 0) -> Sample:
    arm = ArmWindow(states=2500, rate_p50_hz=250.0, rate_p1_hz=240.0, holds=1, faulted=faulted, bus_errors=3)
    return Sample(
        t_s=t_s,
        rss_mb=rss,
        cpu_percent=dict.fromkeys(rss, 10.0),
        arms={"leader": arm},
        rejected=0,
        gated_off=0,
        faults_injected={"drop": 1},
        dead=list(dead),
    )


def test_rss_slope_is_the_linear_fit_in_mb_per_minute() -> None:
    samples = [_sample(60.0 + 10 * k, {"agent": 100.0 + 2.0 * (10 * k / 60), "flat": 50.0}) for k in range(30)]
    slopes = rss_slopes(samples)
    assert slopes["agent"] == pytest.approx(2.0)
    assert slopes["flat"] == pytest.approx(0.0, abs=1e-9)


def test_verdict_passes_a_clean_run_and_fails_growth_crashes_faults_and_drift() -> None:
    flat = [_sample(10.0 * k, {"agent": 100.0, "soak": 50.0 + k}) for k in range(1, 181)]  # 30 min
    steady = {m: [2.0, 2.5, 3.0] for m in range(30)}
    good = verdict(flat, steady, 1800.0)
    assert good.passed, good.notes
    assert "verdict: PASS" in format_verdict(good)[0]
    growing = [_sample(10.0 * k, {"agent": 100.0 + k / 6}) for k in range(1, 181)]  # +1 MB/min
    assert not verdict(growing, steady, 1800.0).passed
    crashed = [*flat[:-1], _sample(1800.0, {"agent": 100.0}, dead=["leader"])]
    assert verdict(crashed, steady, 1800.0).crashed == ["leader"]
    faulted = [*flat[:-1], _sample(1800.0, {"agent": 100.0}, faulted=3)]
    assert not verdict(faulted, steady, 1800.0).passed
    drift = {m: [2.0] if m < 5 else [9.0] for m in range(30)}
    v = verdict(flat, drift, 1800.0)
    assert not v.passed and v.latency_first_p50_ms == 2.0 and v.latency_last_p50_ms == 9.0


def test_minute_table_has_one_row_per_minute() -> None:
    samples = [_sample(10.0 * k, {"agent": 100.0}) for k in range(1, 18)]  # 3 minutes
    rows = minute_table(samples, {0: [2.0], 1: [3.0], 2: [4.0]}, {m: {"leader": [250.0]} for m in range(3)}, "leader")
    assert [r.split("|")[0].strip() for r in rows[2:]] == ["0", "1", "2"]
    assert "3.00" in rows[3]


def test_a_timed_freeze_thaws_by_itself() -> None:
    rig = load_rig(shipped_config("xm430_pair"))
    emu = build_emulator(rig, "leader", clock="manual").start()
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    ch = ArmSideChannel(rig, "leader", emu, session)
    try:
        session.put(
            wire.key(rig.name, "leader", "sim", "fault"),
            wire.encode(
                wire.SimFaultRequest(
                    seq=1, stamp_ns=time.time_ns(), arm="leader", fault="freeze", dxl_id=1, duration_ms=300.0
                )
            ),
        )
        assert wait_for(lambda: 1 in emu.faults.frozen, 5, poll_s=0.005)
        assert wait_for(lambda: 1 not in emu.faults.frozen, 5)
        assert ch.faults_applied == 1
        with pytest.raises(ValueError, match="duration_ms"):
            wire.SimFaultRequest(
                seq=2, stamp_ns=time.time_ns(), arm="leader", fault="freeze", dxl_id=1, duration_ms=-1.0
            )
    finally:
        ch.close()
        session.close()
        emu.stop()


@pytest.mark.slow
def test_igbt_soak_short_run_completes_with_a_verdict(tmp_path) -> None:
    out = tmp_path / "soak.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "server.cli",
            "soak",
            "--seconds",
            "18",
            "--fault-every-s",
            "1",
            "--sample-every-s",
            "6",
            "--seed",
            "3",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    text = proc.stdout + proc.stderr
    assert proc.returncode in (0, 1), text[-3000:]  # 1: a FAIL verdict, which a loaded machine may give
    assert "verdict: PASS" in text or "verdict: FAIL" in text, text[-3000:]
    assert "memory growth (MB/min, linear fit)" in text
    result = json.loads(out.read_text())
    assert len(result["samples"]) >= 2
    last = result["samples"][-1]
    assert set(last["rss_mb"]) >= {"leader", "follower", "coordinator", "router", "soak"}
    assert all(math.isfinite(v) and v > 10 for v in last["rss_mb"].values())
    assert sum(last["faults_injected"].values()) >= 5
    assert all(a["states"] > 0 for a in last["arms"].values())
    assert result["verdict"]["crashed"] == []
