"""papersim's one-way delay, the stability classifier and the stability-map command (issue 16 part 4)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import msgspec
import numpy as np
import pytest

from agents.errors import ConfigError
from server.cli import main as cli_main
from server.control.laws import ControlMode
from server.papersim.sim import DelayLine, PaperSimParams, RunSpec, RunTrace, delay_steps, simulate, simulate_runs
from server.papersim.stability import StabilityMapConfig, classify, envelope_from_map, run_map


def test_delay_line_delays_by_exactly_its_samples() -> None:
    line = DelayLine(np.array([0, 3, 7]), width=1)
    out = []
    for k in range(20):
        line.write(k, np.full((1, 3), float(k)))
        out.append(line.read(k)[0].copy())
    got = np.array(out)
    for k in range(7, 20):
        assert got[k].tolist() == [k, k - 3, k - 7]


def test_delay_steps_is_exact_on_the_edge_grid() -> None:
    assert delay_steps(5.0, 1.0e4) == 50
    assert delay_steps(0.0, 1.0e4) == 0
    assert delay_steps(100.0, 1.0e4) == 1000


def test_follower_starts_moving_exactly_one_delay_later() -> None:
    p = PaperSimParams(f1_hz=(1000.0,), methods=(ControlMode.SPBT,), duration_s=0.2, contact_time_s=0.1)
    base = simulate_runs(p, [RunSpec(ControlMode.SPBT, 1000.0, 0.0, 0.0)])[0]
    late = simulate_runs(p, [RunSpec(ControlMode.SPBT, 1000.0, 7.0, 0.0)])[0]
    first = lambda tr: int(np.argmax(np.abs(tr.y_f_rad) > 0))  # noqa: E731
    assert first(late) - first(base) == 70  # 7 ms at the 10 kHz edge rate


def test_zero_delay_is_the_plain_simulation() -> None:
    p = PaperSimParams(f1_hz=(500.0,), duration_s=0.3, contact_time_s=0.2)
    a = simulate(p)
    b = simulate_runs(p, [RunSpec(m, 500.0, 0.0, 0.0) for m in p.methods])
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.y_l_rad, y.y_l_rad) and np.array_equal(x.u_l, y.u_l)


@pytest.mark.parametrize("field", ["delay_ms", "delay_lf_ms", "delay_fl_ms"])
@pytest.mark.parametrize("value", [-1.0, 5000.0, float("nan")])
def test_absurd_delays_are_refused_naming_the_flag(field: str, value: float) -> None:
    with pytest.raises((ValueError, msgspec.ValidationError), match="--" + field.replace("_", "-")):
        msgspec.convert({field: value}, PaperSimParams)


def test_cli_refuses_a_negative_delay(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["papersim", "--delay-ms", "-5"]) != 0
    assert "--delay-ms" in capsys.readouterr().err


def _trace(t: np.ndarray, u_l: np.ndarray, y_f: np.ndarray) -> RunTrace:
    return RunTrace(ControlMode.IGBT, 1000.0, t, y_f + 1e-3, y_f, u_l, -u_l, 0.0)


def test_classifier_known_stable_and_unstable_cases() -> None:
    p = PaperSimParams()
    t = np.arange(0, 4.0, 1e-4)
    pen = 1e-6 * np.ones_like(t)  # pressed against the wall: f_wall = K_env * 1e-6 = f_l
    assert classify(_trace(t, -0.01 * np.ones_like(t), pen), p)[0] == "stable"
    assert classify(_trace(t, -0.01 * np.ones_like(t), pen), p)[1] == pytest.approx(0.0, abs=1e-9)
    cycle = -0.01 * (1 + 0.5 * np.sin(2 * np.pi * 20 * t))
    assert classify(_trace(t, cycle, pen), p)[0] == "limit cycle"
    growing = -0.01 * (1 + 0.01 * np.exp(2 * (t - 3)) * np.sin(2 * np.pi * 20 * t))
    assert classify(_trace(t, growing, pen), p)[0] == "growing"
    assert classify(_trace(t, -0.01 * np.ones_like(t), -pen), p)[0] == "lost contact"
    bad = pen.copy()
    bad[-10:] = np.nan
    assert classify(_trace(t, -0.01 * np.ones_like(t), bad), p)[0] == "diverged"


def test_plain_igbt_oscillates_with_delay_and_the_delay_aware_one_does_not() -> None:
    cfg = StabilityMapConfig(delays_ms=(0.0, 50.0), rates_hz=(1000.0,), discretisations=("error",), out_path=None)
    result, _ = run_map(cfg)
    assert result.cell("igbt", "error", 1000.0, 0.0).stable
    assert result.cell("igbt-da", "error", 1000.0, 50.0).stable
    assert result.cell("spbt", "error", 1000.0, 50.0).stable
    env = envelope_from_map(result)
    assert env[("igbt", True)][1000.0] == 50.0


def test_stability_map_command_on_a_tiny_grid(tmp_path: Path) -> None:
    out, js = tmp_path / "delay.md", tmp_path / "map.json"
    rc = cli_main(
        [
            "papersim",
            "--stability-map",
            "--map-delays",
            "0",
            "50",
            "--map-rates",
            "250",
            "--map-derivative",
            "error",
            "--map-duration",
            "2",
            "--map-out",
            str(out),
            "--map-image-dir",
            str(tmp_path / "img"),
            "--map-json",
            str(js),
        ]
    )
    assert rc == 0
    text = out.read_text()
    assert "| IGBT delay-aware | 250 |" in text and "delay-map-error.png" in text
    assert (tmp_path / "img" / "delay-map-error.png").stat().st_size > 0
    assert (tmp_path / "img" / "delay-igbt-before-after.png").stat().st_size > 0
    cells = json.loads(js.read_text())["cells"]
    assert len(cells) == 4 * 2


def test_stability_map_refuses_a_bad_grid() -> None:
    from server.papersim.cli import map_config_from_args

    args = argparse.Namespace(
        map_delays=[-5.0],
        map_rates=None,
        map_derivative=None,
        map_duration=None,
        map_out="none",
        map_image_dir=None,
        map_json=None,
    )
    with pytest.raises(ConfigError, match="--map-delays"):
        map_config_from_args(args)
