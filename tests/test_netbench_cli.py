"""``igbt netbench``: its report (pure) and a one-cell run of the real command in namespaces."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from server.netbench import netns, report

ROOT = Path(__file__).resolve().parents[1]


def _cell(
    transport: str, delay_ms: float, loss: float, held: float, longest_ms: float, p50: float
) -> report.MatrixCell:
    return report.MatrixCell(
        transport=transport,
        delay_ms=delay_ms,
        jitter_ms=5.0 if delay_ms else 0.0,
        loss=loss,
        window_s=10.0,
        holds_per_min=6.0,
        held_fraction=held,
        longest_hold_ms=longest_ms,
        hold_reasons={"deadman": 1},
        latency_p50_ms=p50,
        latency_p99_ms=p50 * 2,
        tracking_rms_rad=0.002,
        lag_ms=20.0,
        rate_hz=249.0,
        dropped_packets=10,
    )


def _run() -> report.Run:
    return report.Run(
        rig="xm430_pair",
        rate_hz=250.0,
        deadman_ms=50.0,
        stale_ms=50.0,
        command="igbt netbench",
        load="1.0-2.0",
        started="2026-12-17 05:00 UTC",
        duration_s=600.0,
        cells=[
            _cell("auto", 10.0, 0.05, 0.004, 30.0, 21.0),
            _cell("off", 10.0, 0.05, 0.3, 600.0, 28.0),
            _cell("auto", 10.0, 0.0, 0.0, 0.0, 25.0),
        ],
        cuts=[
            report.CutResult(
                transport="auto",
                down_s=1.0,
                follower_hold_ms=53.0,
                deadman_trip_ms=55.0,
                coordinator_gate_off_ms=60.0,
                resumed_after_replug_ms=None,
            )
        ],
    )


def test_the_goals_are_judged_from_the_figures():
    verdicts = {goal: ok for goal, ok, _ in report.goals(_run())}
    assert verdicts["TCP + UDP samples, 10 ms and 5 % loss: follower held at most 1 % of the time"]
    assert not verdicts["TCP only, 10 ms and 5 % loss: follower held at most 1 % of the time"]
    assert not verdicts["TCP only, 10 ms and 5 % loss: no hold longer than two deadman periods (100 ms)"]
    assert not verdicts["TCP + UDP samples, 10 ms: latency p50 at most 2 x one-way + 2 ms (22 ms)"]
    assert not verdicts["TCP + UDP samples, cut link: teleop resumes within 1 s of the link coming back"]


def test_the_section_replaces_itself_between_the_markers(tmp_path):
    doc = tmp_path / "multi-host.md"
    doc.write_text("# Title\n\nbefore\n")
    section = report.markdown(_run(), "img/netbench.png")
    assert section.startswith(report.BEGIN) and section.rstrip().endswith(report.END)
    assert "| TCP only | 10 ms ±5 | 5 % | 6 | 30.0 % | 600 ms | 28.0 / 56.0 ms |" in section
    assert "**not met**" in section and "![netbench" in section
    report.replace_section(doc, section)
    report.replace_section(doc, section.replace("xm430_pair", "koch"))
    text = doc.read_text()
    assert text.count(report.BEGIN) == 1 and "koch" in text and "before" in text


@pytest.mark.system
def test_one_cell_of_the_real_command(tmp_path):
    why = netns.unavailable(need_iptables=False)
    if why:
        pytest.skip(why)
    doc, out = tmp_path / "doc.md", tmp_path / "run.json"
    doc.write_text("intro\n")
    argv = [str(ROOT / ".venv" / "bin" / "igbt"), "netbench", "--delays", "5", "--losses", "5"]
    argv += ["--window-s", "3", "--transport", "auto", "--cut-s", "0", "--json", str(out), "--doc", str(doc)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    run = json.loads(out.read_text())
    (cell,) = run["cells"]
    assert cell["transport"] == "auto" and cell["delay_ms"] == 5.0 and cell["loss"] == 0.05
    assert cell["rate_hz"] > 50 and cell["dropped_packets"] > 0
    assert cell["latency_p50_ms"] >= 10.0, "the follower -> leader path crosses two 5 ms links"
    assert report.BEGIN in doc.read_text() and "intro" in doc.read_text()


def test_bad_arguments_say_what_to_give():
    igbt = str(ROOT / ".venv" / "bin" / "igbt")
    proc = subprocess.run([igbt, "netbench", "--delays", "ten"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "numbers separated by commas" in proc.stderr
    proc = subprocess.run([igbt, "netbench", "--set", "deadman_ms"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "KEY=TOML_VALUE" in proc.stderr
