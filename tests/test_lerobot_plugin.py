"""LeRobot 0.4.4 itself runs igbt-teleop's plugin (integrations/lerobot, docs/lerobot.md) on an emulated rig.

The rig is real processes over real Zenoh on loopback: router, coordinator, two agents on the emulated
buses of configs/xm430_pair.toml (tests/support/rig_runner.py). LeRobot lives in .venv-lerobot
(scripts/install_lerobot_venv.sh installs the plugin there with eclipse-zenoh and msgspec; the
product's .venv never gets LeRobot). Two ways in, both as LeRobot's code runs them:

- tests/support/lerobot_plugin_check.py: LeRobot's register_third_party_plugins() finds the
  plugin, make_robot_from_config / make_teleoperator_from_config build igbt_follower and
  igbt_leader, 20 observations and actions, and the emulated hand pushes the leader;
- the `lerobot-teleoperate` CLI, as a user types it, for a few seconds (--teleop_time_s), and
  `lerobot-record` for one 3 s episode, whose dataset `igbt dataset info` then reads.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rig_runner import RigRun, free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
LEROBOT_BIN = ROOT / ".venv-lerobot" / "bin"
LEROBOT_PY = LEROBOT_BIN / "python"
CONFIG = ROOT / "configs" / "xm430_pair.toml"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.system,
    pytest.mark.skipif(
        not LEROBOT_PY.exists(),
        reason=f"{LEROBOT_PY} is missing: `make test` builds .venv-lerobot (or `make lerobot-venv`)",
    ),
]


def _env(tmp: Path) -> dict[str, str]:
    return {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf-home"), "HF_LEROBOT_HOME": str(tmp / "lr")}


def _run(cmd: list[str], tmp: Path, timeout: float = 420) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(tmp), timeout=timeout, cwd=tmp, check=False)
    if proc.returncode != 0:
        hint = (
            "\n.venv-lerobot lacks the plugin or its transport: rebuild it (`make lerobot-venv`)"
            if "ModuleNotFoundError" in proc.stderr or "igbt_follower" in proc.stderr
            else ""
        )
        pytest.fail(f"{cmd[0]} exited {proc.returncode}{hint}:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}")
    return proc


@pytest.fixture(scope="module")
def rig(tmp_path_factory: pytest.TempPathFactory):
    # The emulated buses as processes at the emulators' priority: as threads of this process they
    # starved under the suite's load (both buses stopped answering, the agents latched a fault).
    with RigRun(CONFIG, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True) as run:
        yield run


@pytest.fixture(scope="module")
def check(rig: RigRun, tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("lerobot-plugin")
    proc = _run(
        [
            str(LEROBOT_PY),
            str(ROOT / "tests" / "support" / "lerobot_plugin_check.py"),
            "--endpoint",
            rig.endpoint,
            "--rig-config",
            str(CONFIG),
            "--calibration-dir",
            str(tmp / "calibration"),
        ],
        tmp,
    )
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_register_third_party_plugins_finds_both(check: dict) -> None:
    assert "igbt_follower" in check["robot_types"]
    assert "igbt_leader" in check["teleop_types"]
    assert check["robot_class"] == "lerobot_robot_igbt.igbt_follower.IgbtFollower"
    assert check["teleop_class"] == "lerobot_teleoperator_igbt.igbt_leader.IgbtLeader"


def test_features_name_the_rigs_joints(check: dict) -> None:
    # xm430_pair: one joint, "joint1", on each arm.
    assert check["observation_features"] == {
        "joint1.pos": "float",
        "joint1.vel": "float",
        "joint1.cur": "float",
        "joint1.gate": "float",
    }
    assert check["action_features"] == check["teleop_action_features"] == {"joint1.pos": "float"}


def test_connect_calibrated_disconnect(check: dict) -> None:
    assert check["connected_before"] == [False, False]
    assert check["connected"] == [True, True]
    assert check["calibrated"] == [True, True]
    assert check["connected_after"] == [False, False]


def test_observations_and_actions_in_si_units(check: dict) -> None:
    obs, actions, sent = check["observations"], check["actions"], check["sent"]
    assert len(obs) == len(actions) == len(sent) == 20
    assert check["finite"]
    for o in obs:
        assert set(o) == set(check["observation_features"])
        assert abs(o["joint1.pos"]) < 2.5  # radians within the joint's limits, not ticks or degrees
        assert abs(o["joint1.cur"]) < 10.0  # amperes (XM430: 2.3 A stall)
        assert 0.0 <= o["joint1.gate"] < 10.0  # the IGBT gate, A
    for a, s in zip(actions, sent):
        assert set(a) == set(s) == {"joint1.pos"}
        assert abs(a["joint1.pos"]) < 2.5
        # send_action returns the follower's goal: the coordinator follows the leader (beta 1).
        assert abs(s["joint1.pos"] - a["joint1.pos"]) < 0.2


def test_pushed_leader_shows_in_get_action_and_follower(check: dict) -> None:
    push = check["push"]
    assert push["reached"], f"the leader or follower never reached the pushed pose: {push}"
    assert push["why"]["pairs"], push
    assert abs(push["action"]["joint1.pos"] - push["start"]) > 0.3
    assert abs(push["observation"]["joint1.pos"] - push["target"]) < 0.1


def test_connect_refuses_a_stopped_rig_with_the_reason(check: dict) -> None:
    stopped = check["stopped_connect"]
    assert stopped["refused"].startswith("RigStateError: "), stopped
    assert "not following" in stopped["refused"] and "stop" in stopped["refused"], stopped
    assert stopped["connected_after_refusal"] is False
    assert stopped["following_again"], stopped


EXIT_WHILE_CONNECTED = """
import sys
from pathlib import Path
from lerobot.teleoperators import TeleoperatorConfig, make_teleoperator_from_config
from lerobot.utils.import_utils import register_third_party_plugins
register_third_party_plugins()
cfg = TeleoperatorConfig.get_choice_class("igbt_leader")(
    rig_config=sys.argv[1], endpoint=sys.argv[2], calibration_dir=Path(sys.argv[3]), connect_timeout_s=60.0
)
teleop = make_teleoperator_from_config(cfg)
teleop.connect()
teleop.get_action()
sys.exit(3)  # as lerobot-teleoperate does when robot.connect() raises: the teleoperator stays connected
"""


def test_a_cli_that_fails_while_connected_still_exits(rig: RigRun, tmp_path: Path) -> None:
    # Zenoh callbacks in Python threads kept the interpreter alive: lerobot-teleoperate hung at exit
    # after its robot's connect() raised. The plugin's subscriptions are polled channels now.
    cmd = [str(LEROBOT_PY), "-c", EXIT_WHILE_CONNECTED, str(CONFIG), rig.endpoint, str(tmp_path / "cal")]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(tmp_path), timeout=180, check=False)
    except subprocess.TimeoutExpired:
        pytest.fail("a LeRobot process with a connected igbt_leader did not exit within 180 s of sys.exit")
    assert proc.returncode == 3, proc.stderr[-2000:]


def test_lerobot_teleoperate_cli(rig: RigRun, tmp_path: Path) -> None:
    proc = _run(
        [
            str(LEROBOT_BIN / "lerobot-teleoperate"),
            "--robot.type=igbt_follower",
            f"--robot.rig_config={CONFIG}",
            f"--robot.endpoint={rig.endpoint}",
            f"--robot.calibration_dir={tmp_path / 'cal'}",
            "--teleop.type=igbt_leader",
            f"--teleop.rig_config={CONFIG}",
            f"--teleop.endpoint={rig.endpoint}",
            f"--teleop.calibration_dir={tmp_path / 'cal'}",
            "--robot.connect_timeout_s=60",
            "--teleop.connect_timeout_s=60",
            "--fps=30",
            "--teleop_time_s=3",
        ],
        tmp_path,
    )
    text = proc.stdout + proc.stderr
    # Its loop line, printed every iteration: LeRobot's loop ran against the rig.
    loops = [line for line in text.replace("\x1b[1A", "\n").splitlines() if "Teleop loop time" in line]
    assert len(loops) >= 30, text[-3000:]
    hz = [float(line.split("(")[1].split(" Hz")[0]) for line in loops[5:]]
    assert not any(math.isnan(h) for h in hz)
    # Its logged config holds the plugin's own options, parsed from the flags by draccus.
    assert f"'rig_config': '{CONFIG}'" in text
    assert f"'endpoint': '{rig.endpoint}'" in text


def test_lerobot_record_cli_and_igbt_dataset_info(rig: RigRun, tmp_path: Path) -> None:
    root = tmp_path / "dataset"
    _run(
        [
            str(LEROBOT_BIN / "lerobot-record"),
            "--robot.type=igbt_follower",
            f"--robot.rig_config={CONFIG}",
            f"--robot.endpoint={rig.endpoint}",
            f"--robot.calibration_dir={tmp_path / 'cal'}",
            "--teleop.type=igbt_leader",
            f"--teleop.rig_config={CONFIG}",
            f"--teleop.endpoint={rig.endpoint}",
            f"--teleop.calibration_dir={tmp_path / 'cal'}",
            "--robot.connect_timeout_s=60",
            "--teleop.connect_timeout_s=60",
            "--dataset.repo_id=local/igbt_plugin",
            f"--dataset.root={root}",
            "--dataset.single_task=hold still",
            "--dataset.fps=30",
            "--dataset.num_episodes=1",
            "--dataset.episode_time_s=3",
            "--dataset.reset_time_s=0",
            "--dataset.push_to_hub=false",
            "--play_sounds=false",
        ],
        tmp_path,
    )
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["robot_type"] == "igbt_follower"
    assert info["total_episodes"] == 1 and info["total_frames"] > 10
    assert info["features"]["observation.state"]["names"] == ["joint1.pos", "joint1.vel", "joint1.cur", "joint1.gate"]
    assert info["features"]["action"]["names"] == ["joint1.pos"]
    # The product's own reader takes what LeRobot wrote.
    out = subprocess.run(
        [sys.executable, "-m", "server.cli", "dataset", "info", str(root)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    assert "robot type  igbt_follower" in out.stdout
    assert "joint1.pos, joint1.vel, joint1.cur, joint1.gate" in out.stdout
