"""`igbt experiment pair`: the paper's actuator-module experiment through the whole stack.

Fast tests check the metrics on made-up series and the derived rig config's
round trip through TOML; the slow ones run IGBT and SPBT for real (router,
coordinator and agents as processes, the emulated XM430 pair, Zenoh on
loopback) and check what the paper's Sec. IV-B says physically: IGBT reaches
the obstacle sooner than SPBT at the same torque, and the follower stops at it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import msgspec
import numpy as np
import pytest

from agents.config import load_rig
from agents.errors import IgbtError
from server.experiments.cli import pair_main as main
from server.experiments.harness import rig_toml, write_rig
from server.experiments.metrics import Stream, compute
from server.experiments.pair import PairExperimentConfig, derive_rig
from server.experiments.plot import plot_grid

pytestmark = pytest.mark.system

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "xm430_pair.toml"
OBSTACLE = 0.6
TORQUE = 0.3


# -- metrics on made-up series -----------------------------------------------------------------------
def _ramp_then_contact(t_contact: float, oscillation_a: float = 0.0) -> tuple[Stream, Stream]:
    t = np.arange(-0.2, 3.0, 0.001)
    q = np.clip(np.where(t > 0, t / t_contact, 0.0), 0.0, 1.0) * OBSTACLE
    i_f = np.where(t > t_contact, 0.1 + oscillation_a * np.sin(2 * np.pi * 30 * t), 0.0)
    return Stream(t, q + np.where(t > t_contact, 0.01, 0.0), -i_f), Stream(t, q, i_f)


def test_metrics_of_a_clean_contact():
    lead, foll = _ramp_then_contact(0.8)
    m = compute(lead, foll, OBSTACLE)
    assert m.time_to_contact_s == pytest.approx(0.8 * (1 - 0.005 / OBSTACLE), abs=2e-3)
    assert m.penetration_rad == pytest.approx(0.0, abs=1e-9)
    assert m.contact_current_std_a == pytest.approx(0.0, abs=1e-9)
    assert m.action_reaction_residual == pytest.approx(0.0, abs=1e-9)
    assert m.settled_window_s[0] == pytest.approx(0.5 * (m.time_to_contact_s + 3.0), abs=2e-3)
    assert m.leader_overshoot_rad == pytest.approx(0.01, abs=1e-9)  # within 0.5 s of the contact


def test_metrics_see_oscillation_and_no_contact():
    lead, foll = _ramp_then_contact(0.8, oscillation_a=0.2)
    m = compute(lead, foll, OBSTACLE)
    assert m.contact_current_std_a == pytest.approx(0.2 / math.sqrt(2), rel=0.05)
    far = compute(lead, foll, OBSTACLE + 1.0)
    assert math.isnan(far.time_to_contact_s) and math.isnan(far.contact_current_std_a)
    assert far.penetration_rad == 0.0 and math.isnan(far.leader_overshoot_rad)


def test_samples_in_which_an_agent_held_leave_the_contact_window():
    lead, foll = _ramp_then_contact(0.8)
    kick = (foll.t_s > 2.5) & (foll.t_s < 2.6)  # a deadman trip: the follower's current jumps
    foll = Stream(foll.t_s, foll.q_rad, np.where(kick, 2.0, foll.current_a))
    assert compute(lead, foll, OBSTACLE).contact_current_std_a > 0.1
    assert compute(lead, foll, OBSTACLE, held=kick).contact_current_std_a == pytest.approx(0.0, abs=1e-9)


def test_derived_rig_round_trips_through_toml(tmp_path):
    cfg = PairExperimentConfig(mode="frbt", rate_hz=100.0, obstacle_rad=OBSTACLE)
    rig = derive_rig(load_rig(CONFIG), cfg)
    back = write_rig(rig, tmp_path / "elsewhere" / "rig.toml")  # urdf paths must survive the move
    assert b"path =" not in rig_toml(rig)
    assert back.coordinator.mode == "frbt" and back.coordinator.rate_hz is None
    assert {a.rate_hz for a in back.arms.values()} == {100.0}
    assert back.arm("follower").sim.single_link.obstacle_rad == OBSTACLE
    assert Path(back.resolve(back.arm("leader").urdf)).is_file()
    strip = lambda r: msgspec.to_builtins(msgspec.structs.replace(r, path=""))  # noqa: E731
    assert strip(back) == strip(load_rig(tmp_path / "elsewhere" / "rig.toml"))


def test_bad_options_say_what_is_valid():
    from agents.errors import ConfigError

    with pytest.raises(ConfigError, match="spbt, frbt, igbt"):
        PairExperimentConfig(mode="pd")
    with pytest.raises(ConfigError, match="--rate"):
        PairExperimentConfig(rate_hz=0.0)


# -- the whole stack ------------------------------------------------------------------------------------
def _run(cfg: PairExperimentConfig) -> None:
    """One run; a second one if an agent died of a bus timeout, which a machine loaded by other work
    can cause (a starved emulator answers late). Start-ups are retried inside ``main`` already."""
    try:
        main(cfg)
    except IgbtError:
        main(cfg)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiment")
    results = {}
    for mode in ("igbt", "spbt"):
        cfg = PairExperimentConfig(
            mode=mode,
            rate_hz=250.0,
            torque_n_m=TORQUE,
            obstacle_rad=OBSTACLE,
            duration_s=4.0,  # SPBT drags the pushed leader: on a loaded machine contact can take 2-3 s
            json_path=str(out / f"{mode}.json"),
            plot_path=str(out / f"{mode}.png"),
            quiet=True,
        )
        _run(cfg)
        results[mode] = json.loads(Path(cfg.json_path).read_text()), Path(cfg.plot_path)
    return results


FIELDS = (
    "mode",
    "target_rate_hz",
    "time_to_contact_s",
    "penetration_rad",
    "contact_current_std_a",
    "action_reaction_residual",
    "rate_hz",
)
SERIES = ("t_s", "q_leader_rad", "q_follower_rad", "i_leader_a", "i_follower_a")


@pytest.mark.slow
def test_json_has_the_fields_and_finite_metrics(runs):
    for mode, (data, png) in runs.items():
        assert all(k in data for k in FIELDS), sorted(data)
        assert data["mode"] == mode and data["target_rate_hz"] == 250.0
        for k in FIELDS[2:]:
            assert isinstance(data[k], float) and math.isfinite(data[k]), (mode, k, data[k])
        assert 0.0 < data["rate_hz"] <= 1.05 * 250.0
        lengths = {len(data["series"][k]) for k in SERIES}
        assert len(lengths) == 1 and lengths.pop() > 100
        assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_igbt_reaches_the_obstacle_sooner_than_spbt(runs):
    igbt, spbt = runs["igbt"][0], runs["spbt"][0]
    assert igbt["time_to_contact_s"] < spbt["time_to_contact_s"], (igbt["time_to_contact_s"], spbt["time_to_contact_s"])


@pytest.mark.slow
def test_the_follower_stops_at_the_obstacle(runs):
    for mode, (data, _) in runs.items():
        assert 0.0 <= data["penetration_rad"] < 0.03, (mode, data["penetration_rad"])
        q_f = np.array(data["series"]["q_follower_rad"])
        t = np.array(data["series"]["t_s"])
        settled = q_f[t >= data["settled_window_s"][0]]
        assert np.all(np.abs(settled - OBSTACLE) < 0.03), (mode, settled.min(), settled.max())


@pytest.mark.slow
def test_fig6_grid_from_the_runs(runs, tmp_path):
    from server.experiments.pair import PairResult

    results = [msgspec.convert(d, PairResult) for d, _ in runs.values()]
    png = plot_grid(results, tmp_path / "grid.png")
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_report_merge_keeps_the_least_disturbed_run(tmp_path):
    from server.experiments.report import CaseRun, merge

    base = PairExperimentConfig()
    lead, foll = _ramp_then_contact(0.8)
    from agents import messages as wire
    from server.experiments.pair import build_result

    def states(stream, arm, holding):
        return [
            wire.ArmState(
                seq=k,
                stamp_ns=int(t * 1e9),
                arm=arm,
                q_rad=[q],
                dq_rad_s=[0.0],
                current_a=[i],
                hardware_error=[0],
                servo=["position"],
                torque_on=[True],
                goal_position_rad=[q],
                goal_current_a=[0.0],
                holding=holding and k % 2 == 0,
                tick_rate_hz=250.0,
            )
            for k, (t, q, i) in enumerate(zip(stream.t_s[::20], stream.q_rad[::20], stream.current_a[::20]))
        ]

    calm = build_result(base, OBSTACLE, 0.12, 0, states(lead, "leader", False), states(foll, "follower", False), [], [])
    busy = build_result(base, OBSTACLE, 0.12, 0, states(lead, "leader", True), states(foll, "follower", True), [], [])
    assert busy.holding_fraction > 0.4 and calm.holding_fraction == 0.0
    merged = merge(
        [
            [CaseRun("igbt", 1000.0, "proposed", busy, runs_made=3)],
            [CaseRun("igbt", 1000.0, "proposed", None, "died", runs_made=1)],
            [CaseRun("igbt", 1000.0, "proposed", calm, runs_made=1)],
        ]
    )
    assert len(merged) == 1 and merged[0].result is calm and merged[0].runs_made == 5
