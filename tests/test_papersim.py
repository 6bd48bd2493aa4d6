"""Physical invariants of the paper's numerical simulation (Sec. IV-A)."""

import json

import numpy as np
import pytest

from server.cli import main as cli_main
from server.papersim.metrics import compute_metrics
from server.papersim.sim import PaperSimParams, simulate

pytestmark = pytest.mark.slow  # real processes or long simulations: not in make test-fast


def metrics(params):
    return {(m.method, m.f1_hz): m for m in (compute_metrics(t, params.contact_time_s) for t in simulate(params))}


@pytest.fixture(scope="module")
def default_runs():
    return metrics(PaperSimParams())


@pytest.fixture(scope="module")
def settled_runs():
    return metrics(PaperSimParams(duration_s=5.0))


def test_nothing_diverges_at_table_one(default_runs):
    assert not any(m.diverged for m in default_runs.values())


@pytest.mark.parametrize("f1", [1000.0, 100.0])
def test_igbt_contact_error_converges_to_force_over_kp(settled_runs, f1):
    assert settled_runs[("igbt", f1)].contact_error_rad == pytest.approx(0.01 / 10.0, rel=0.01)
    assert settled_runs[("spbt", f1)].contact_error_rad == pytest.approx(0.01 / 10.0, rel=0.01)


def test_igbt_contact_error_tracks_other_force_and_gain():
    p = PaperSimParams(force_n_m=0.03, kp=15.0, duration_s=6.0, f1_hz=(500.0,))
    m = metrics(p)[("igbt", 500.0)]
    assert m.contact_error_rad == pytest.approx(0.03 / 15.0, rel=0.02)


@pytest.mark.parametrize("f1", [1000.0, 100.0])
def test_igbt_free_motion_matches_frbt(default_runs, f1):
    igbt, frbt = default_runs[("igbt", f1)], default_runs[("frbt", f1)]
    assert igbt.free_speed_rad_s == pytest.approx(frbt.free_speed_rad_s, rel=0.02)
    assert igbt.free_speed_rad_s > 0.3


@pytest.mark.parametrize("f1", [1000.0, 100.0])
def test_spbt_is_much_slower_than_both(default_runs, f1):
    spbt = default_runs[("spbt", f1)].free_speed_rad_s
    assert spbt < 0.1 * default_runs[("igbt", f1)].free_speed_rad_s
    assert spbt < 0.1 * default_runs[("frbt", f1)].free_speed_rad_s


@pytest.mark.parametrize("f1", [1000.0, 100.0])
def test_frbt_rebounds_far_more_than_igbt(default_runs, f1):
    frbt, igbt = default_runs[("frbt", f1)], default_runs[("igbt", f1)]
    assert frbt.rebound_rad > 0.05
    assert frbt.rebound_rad > 100 * max(igbt.rebound_rad, 1e-5)


def test_invariants_hold_at_other_parameters():
    p = PaperSimParams(inertia_kg_m2=2e-3, damping_n_m_s_per_rad=2e-2, kp=20.0, kd=3.0, f1_hz=(250.0,))
    m = metrics(p)
    igbt, frbt, spbt = m[("igbt", 250.0)], m[("frbt", 250.0)], m[("spbt", 250.0)]
    assert not (igbt.diverged or frbt.diverged or spbt.diverged)
    assert igbt.free_speed_rad_s == pytest.approx(frbt.free_speed_rad_s, rel=0.02)
    assert spbt.free_speed_rad_s < 0.1 * igbt.free_speed_rad_s
    assert frbt.rebound_rad > 100 * max(igbt.rebound_rad, 1e-5)


def test_error_derivative_reproduces_spbt_rate_sensitivity():
    m = metrics(PaperSimParams(derivative_on="error", methods=PaperSimParams().methods[:1]))
    drop = 1 - m[("spbt", 100.0)].free_speed_rad_s / m[("spbt", 1000.0)].free_speed_rad_s
    assert 0.7 < drop < 0.95  # the paper reports about 84 %


def test_penetration_is_measured_from_the_wall(default_runs):
    m = default_runs[("igbt", 1000.0)]
    assert 0 < m.penetration_rad < 0.01


def test_cli_writes_json_and_plot(tmp_path, capsys):
    out_json, out_png = tmp_path / "r.json", tmp_path / "r.png"
    rc = cli_main(
        [
            "papersim",
            "--f1",
            "200",
            "--duration",
            "1.5",
            "--contact-time",
            "0.5",
            "--json",
            str(out_json),
            "--plot",
            str(out_png),
        ]
    )
    assert rc == 0
    data = json.loads(out_json.read_text())
    assert data["params"]["f1_hz"] == [200.0]
    assert data["params"]["kp"] == 10.0
    assert {r["method"] for r in data["runs"]} == {"spbt", "frbt", "igbt"}
    keys = {"method", "f1_hz", "free_speed_rad_s", "contact_error_rad", "rebound_rad", "penetration_rad", "diverged"}
    assert all(keys <= set(r) for r in data["runs"])
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "igbt" in capsys.readouterr().out


def test_cli_rejects_bad_values_with_the_name(capsys):
    assert cli_main(["papersim", "--duration", "0.5", "--contact-time", "1.0"]) == 1
    assert "contact_time_s" in capsys.readouterr().err


def test_diverged_runs_are_flagged_and_json_stays_strict(tmp_path):
    out_json = tmp_path / "d.json"
    assert cli_main(["papersim", "--derivative", "error", "--f1", "1000", "--json", str(out_json)]) == 0
    data = json.loads(out_json.read_text())  # strict JSON even with NaN metrics
    frbt = next(r for r in data["runs"] if r["method"] == "frbt")
    assert frbt["diverged"] is True and frbt["contact_error_rad"] is None


def test_tick_schedule_counts_f1_ticks():
    from server.papersim.sim import _tick_schedule

    ticks = _tick_schedule(20001, 1e4, 100.0)
    assert ticks.sum() == 201 and ticks[0] and ticks[100] and not ticks[50]
    assert np.all(np.diff(np.flatnonzero(ticks)) == 100)
