"""server.ui.status and server.ui.traces from real Zenoh messages; server.ui.ui_cli arguments."""

import argparse
import time
from pathlib import Path

import numpy as np
import pytest
from rig_runner import free_tcp_port

from agents import messages as wire
from agents.config import load_rig
from agents.dynamixel.table import HardwareError
from agents.errors import ConfigError
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import wait_for
from server.ui import ui_cli
from server.ui.status import process_rows, status_html
from server.ui.telemetry import Telemetry
from server.ui.traces import SERIES_LABELS, joint_choices, trace_arrays

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "xm430_pair.toml"
BIMANUAL = Path(__file__).resolve().parent / "data" / "bimanual_xm430.toml"


@pytest.fixture()
def rig_and_telemetry():
    rig = load_rig(CONFIG)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = open_session(ZenohConfig(mode="peer", listen=(ep,)))
    b = open_session(ZenohConfig(mode="peer", connect=(ep,)))
    tel = Telemetry(rig, b, trace_rate_hz=50.0)
    yield rig, tel, a
    tel.close()
    b.close()
    a.close()


def _state(arm, seq=1, **kw):
    base = {
        "seq": seq,
        "stamp_ns": time.time_ns(),
        "arm": arm,
        "q_rad": [0.2],
        "dq_rad_s": [0.0],
        "current_a": [0.1],
        "hardware_error": [0],
        "servo": ["position"],
        "torque_on": [True],
        "goal_position_rad": [0.2],
        "goal_current_a": [0.5],
        "tick_rate_hz": 498.0,
        "bus_errors": 3,
    }
    base.update(kw)
    return wire.ArmState(**base)


def test_status_shows_liveliness_rates_latency_and_decoded_hardware_errors(rig_and_telemetry):
    rig, tel, sender = rig_and_telemetry
    token = sender.liveliness().declare_token(wire.key(rig.name, "alive", "follower"))
    pub_f = sender.declare_publisher(wire.key(rig.name, "follower", "state"))
    pub_l = sender.declare_publisher(wire.key(rig.name, "leader", "state"))
    err = int(HardwareError.OVERLOAD)
    assert wait_for(
        lambda: (
            (
                pub_f.put(
                    wire.encode(_state("follower", hardware_error=[err], holding=True, hold_reason="stop button"))
                )
                or True
            )
            and (pub_l.put(wire.encode(_state("leader", latency_ns=2_500_000))) or True)
            and tel.state("follower") is not None
            and tel.state("leader") is not None
            and tel.alive()["follower"]
        ),
        5,
    )
    html = status_html(rig, tel)
    assert "follower alive" in html and "leader lost" in html and "coordinator lost" in html
    assert "498 Hz" in html and "bus errors 3" in html
    assert "latency 2.50 ms" in html
    assert "joint1 (ID 1): overload" in html and "reboot" in html
    assert "follower</b> " in html and "held by STOP" in html  # STOP: the operator's state, no hold badge
    assert "hold: stop button" not in html
    assert dict(process_rows(rig, tel))["follower"] is True
    pub_l.put(b"not msgpack")
    assert wait_for(lambda: "ui ArmState.invalid: 1" in status_html(rig, tel), 5)
    token.undeclare()


def test_traces_band_is_symmetric_and_the_follower_trace_removes_the_feedforward(rig_and_telemetry):
    rig, tel, sender = rig_and_telemetry
    pub_s = sender.declare_publisher(wire.key(rig.name, "coordinator", "status"))
    pub_f = sender.declare_publisher(wire.key(rig.name, "follower", "state"))
    status = wire.CoordinatorStatus(
        seq=1,
        stamp_ns=time.time_ns(),
        rig=rig.name,
        mode="igbt",
        feedforward=True,
        stopped=False,
        pairs=[
            wire.PairStatus(
                name="pair",
                gate_a=[0.4],
                feedforward_a=[0.1],
                follower_current_a=[0.5],
                leader_current_a=[0.2],
                gated_off=False,
            )
        ],
        rate_hz=1.0,
        state_age_ms={},
        latency_ms={},
        rejected={},
        alive={},
        faults=[],
    )
    assert wait_for(
        lambda: (
            (pub_s.put(wire.encode(status)) or True)
            and (pub_f.put(wire.encode(_state("follower", current_a=[0.5], q_rad=[0.7]))) or True)
            and tel.status() is not None
            and tel.state("follower") is not None
        ),
        5,
    )
    n = tel.traces["pair"].appended
    assert wait_for(lambda: tel.traces["pair"].appended > n + 2, 5)
    data = trace_arrays(tel, "pair", 0)
    assert len(data) == len(SERIES_LABELS)
    x, up, down, _lead, foll, _q_l, q_f = data
    assert x[-1] == 0.0 and np.all(x <= 0.0) and x[0] >= -10.0
    assert up[-1] == pytest.approx(0.4) and down[-1] == pytest.approx(-0.4)
    assert foll[-1] == pytest.approx(0.5 - 0.1)
    assert q_f[-1] == pytest.approx(0.7)


def test_joint_choices_name_the_pair_on_multi_pair_rigs():
    assert joint_choices(load_rig(CONFIG)) == {"joint1": ("pair", 0)}
    rig = load_rig(BIMANUAL)
    choices = joint_choices(rig)
    assert len(choices) == len(rig.pairs) and all(":" in label for label in choices)


def test_cli_placements_and_defaults():
    rig = load_rig(CONFIG)
    got = ui_cli.parse_placements(["leader=0,0.3,0", "follower=0,-0.3,0,180"], rig.arms)
    assert got["follower"].yaw_deg == 180.0 and got["leader"].xyz_m == (0.0, 0.3, 0.0)
    with pytest.raises(ConfigError, match="no arm 'elbow'"):
        ui_cli.parse_placements(["elbow=0,0,0"], rig.arms)
    with pytest.raises(ConfigError, match="ARM=X,Y,Z"):
        ui_cli.parse_placements(["leader"], rig.arms)
    p = argparse.ArgumentParser()
    ui_cli.add_arguments(p)
    args = p.parse_args(["--config", str(CONFIG)])
    assert (args.host, args.port, args.nice) == ("127.0.0.1", 8080, 10)


def test_a_non_loopback_host_gets_the_no_authentication_warning():
    assert ui_cli.host_warning("127.0.0.1") is None and ui_cli.host_warning("localhost") is None
    text = ui_cli.host_warning("0.0.0.0")
    assert text is not None and "no authentication" in text and "0.0.0.0" in text


def test_the_ui_command_is_registered():
    from server.cli import COMMANDS

    assert COMMANDS["ui"][0] == "server.ui.ui_cli"


def test_the_link_panel_shows_each_process_link_and_the_warnings(rig_and_telemetry):
    from server.ui.link_panel import link_html

    rig, tel, sender = rig_and_telemetry
    assert "no coordinator status yet" in link_html(rig, tel)
    pub_s = sender.declare_publisher(wire.key(rig.name, "coordinator", "status"))
    warning = "follower: commands take about 104 ms across the network and its deadman_ms is 50"
    status = wire.CoordinatorStatus(
        seq=1,
        stamp_ns=time.time_ns(),
        rig=rig.name,
        mode="igbt",
        feedforward=True,
        stopped=False,
        pairs=[],
        rate_hz=1.0,
        state_age_ms={},
        latency_ms={},
        rejected={},
        alive={},
        faults=[],
        links={
            "coordinator": wire.LinkStatus(samples="tcp", requests="tcp", rtt_ms=0.0),
            "follower": wire.LinkStatus(
                samples="udp", rtt_ms=21.5, clock_offset_ms=-5000.2, loss=0.05, holds_per_min=9
            ),
        },
        delay_ms={"pair": 25.0},
        warnings=[warning],
    )
    assert wait_for(lambda: (pub_s.put(wire.encode(status)) or True) and tel.status() is not None, 5)
    html = link_html(rig, tel)
    assert "<b>follower</b>" in html and "udp" in html and "21.5 ms" in html and "-5.00 s" in html
    assert "5.0 %" in html and ">9<" in html  # loss and holds above their marks, as badges
    assert "25.0 ms one-way (IGBT gate shaped for it)" in html
    assert "deadman_ms is 50" in html and "leader" in html  # the leader has sent no state yet
    assert "deadman_ms is 50" in status_html(rig, tel)  # the Live tab repeats the warnings


def test_a_faulted_arm_without_its_token_is_faulted_not_lost_and_its_fault_is_said_once(rig_and_telemetry):
    rig, tel, sender = rig_and_telemetry
    pty = "/tmp/tmpq1w2e3/follower.pty"
    fault = (
        f"BusCommunicationError: read Present Position on {pty} failed after 3 attempt(s): There is no "
        f"status packet! from IDs [1]. Check the motors are powered (`igbt scan --port {pty}`), and the cable"
    )
    pub_f = sender.declare_publisher(wire.key(rig.name, "follower", "state"))
    pub_s = sender.declare_publisher(wire.key(rig.name, "coordinator", "status"))
    reason = f"follower: {fault}"
    status = wire.CoordinatorStatus(
        seq=1,
        stamp_ns=time.time_ns(),
        rig=rig.name,
        mode="igbt",
        feedforward=True,
        stopped=False,
        pairs=[
            wire.PairStatus(
                name="pair",
                gate_a=[0.0],
                feedforward_a=[0.0],
                follower_current_a=[0.0],
                leader_current_a=[0.0],
                gated_off=True,
                reason=reason,
            )
        ],
        rate_hz=0.0,
        state_age_ms={},
        latency_ms={},
        rejected={},
        alive={},
        faults=[f"pair: {reason}"],
    )
    # the agent withdrew its token on the fault, but still publishes (agents/agent.py wait_for_recovery)
    msg = _state("follower", holding=True, hold_reason=fault, fault=fault, tick_rate_hz=231.0)
    assert wait_for(
        lambda: (
            (pub_f.put(wire.encode(msg)) or True)
            and (pub_s.put(wire.encode(status)) or True)
            and tel.state("follower") is not None
            and tel.status() is not None
        ),
        5,
    )
    page = status_html(rig, tel)
    assert "follower faulted" in page and "follower lost" not in page
    assert "231 Hz" not in page  # the rate from before the fault is blanked
    assert page.count("failed after 3 attempt") == 2  # the one-line summary, and the full text folded once
    folded = page[page.index("</summary>") : page.index("</details>")]
    assert pty in folded  # the whole message, path included, only in the folded details
    outside = page.replace(folded, "")
    assert "bus lost: read Present Position on the pty" in outside and "/tmp" not in outside
    assert "pair gated off: follower faulted" in page
    assert "igbt emulate" in page  # the fault names a pty: an emulated bus, so no `igbt scan` on it
