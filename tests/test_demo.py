"""`igbt demo` end to end on the XM430 pair (real router, coordinator, agents, emulators; no UI):
the status line shows the pushed joint, the follower follows the pushed leader to its obstacle,
and there the gate pushes the leader back as hard as it is pushed; a wrong --push-joint names
the valid ones."""

from __future__ import annotations

import re
import threading

import pytest
from rig_runner import free_tcp_port

from agents.config import load_rig, shipped_config
from agents.dynamixel.table import get_model
from agents.errors import ConfigError
from server.demo import DemoConfig, main, watched_joint

pytestmark = [pytest.mark.slow, pytest.mark.system]

STATUS = re.compile(r"follower q=(?P<qf>[-+]\d+\.\d+).*leader q=(?P<ql>[-+]\d+\.\d+).*gate=(?P<gate>\d+\.\d+) A")
"""A status line: the arms in name order (follower, leader), then the pair's gate."""


def test_demo_pushes_the_leader_into_contact_and_prints_it(capsys) -> None:
    config = DemoConfig(
        rig="xm430_pair",
        listen=f"tcp/127.0.0.1:{free_tcp_port()}",
        ui=False,
        echo=False,
        push_n_m=0.3,
        push_joint="joint1",
        duration_s=12.0,
    )
    assert main(config, threading.Event()) == 0
    out = capsys.readouterr().out
    rows = [m.groupdict() for m in map(STATUS.search, out.splitlines()) if m]
    assert len(rows) >= 5, out
    last = rows[-1]
    # Both links start at 0; the follower's obstacle is at +0.8 rad (configs/xm430_pair.toml).
    assert float(last["qf"]) == pytest.approx(0.8, abs=0.05), f"the follower is not at its obstacle:\n{out}"
    assert abs(float(last["ql"]) - float(last["qf"])) < 0.1, f"the leader passed through the contact:\n{out}"
    # Action and reaction: the gate's torque on the leader balances the push (XM430-W350: 4.1 N*m / 2.3 A).
    kt = get_model("XM430-W350").torque_constant_n_m_per_a
    assert float(last["gate"]) * kt == pytest.approx(0.3, rel=0.2), f"the leader does not feel the push back:\n{out}"
    assert "stopped" in out


def test_a_wrong_push_joint_names_the_valid_ones() -> None:
    rig = load_rig(shipped_config("aloha"))
    assert watched_joint(rig, "shoulder") == 1
    with pytest.raises(ConfigError, match="valid: waist, shoulder, elbow"):
        watched_joint(rig, "shoulder_lift")
