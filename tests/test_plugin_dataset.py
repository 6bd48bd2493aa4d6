"""How `igbt replay` finds the rig's pairs in a dataset the LeRobot plugin's features name
(server/recording/plugin_dataset.py), checked against the plugin's own naming
(integrations/lerobot/lerobot_robot_igbt/rig_client.py, loaded by path: it needs no LeRobot)."""

from __future__ import annotations

import functools
import importlib.util
import sys
from pathlib import Path

import pytest

from agents.config import load_rig
from server.recording.lerobot_meta import DatasetError
from server.recording.plugin_dataset import _pairs_of

ROOT = Path(__file__).resolve().parents[1]


@functools.cache
def _rig_client():
    path = ROOT / "integrations" / "lerobot" / "lerobot_robot_igbt" / "rig_client.py"
    spec = importlib.util.spec_from_file_location("igbt_plugin_rig_client", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def _stems(joints) -> list[str]:
    return [j.feature for j in joints]


@pytest.mark.parametrize("rig_name", ["koch", "aloha", "xm430_pair", "openmanipulator_x"])
def test_leader_and_follower_features_match_and_replay_finds_every_pair(rig_name: str) -> None:
    rc = _rig_client()
    rig = load_rig(ROOT / "configs" / f"{rig_name}.toml")
    follower, leader = rc.side_joints(rig, "follower", []), rc.side_joints(rig, "leader", [])
    assert _stems(follower) == _stems(leader)  # lerobot-record pairs them by name
    assert [p.name for p in _pairs_of(rig, _stems(follower))] == [p.name for p in rig.pairs]


def test_aloha_features_are_prefixed_by_pair_and_carry_beta() -> None:
    rc = _rig_client()
    rig = load_rig(ROOT / "configs" / "aloha.toml")
    leader = rc.side_joints(rig, "leader", ["right_leader", "left_leader"])
    assert leader[0].feature == "right_waist" and leader[7].feature == "left_waist"
    assert leader[6].feature == "right_gripper" and leader[6].beta == pytest.approx(2.49)
    # The order the user gave is the dataset's order, and replay follows it.
    assert [p.name for p in _pairs_of(rig, _stems(leader))] == ["right", "left"]


def test_side_joints_refuses_an_arm_of_the_other_side() -> None:
    rc = _rig_client()
    rig = load_rig(ROOT / "configs" / "aloha.toml")
    with pytest.raises(ValueError, match="no follower arm 'left_leader'"):
        rc.side_joints(rig, "follower", ["left_leader"])


def test_one_aloha_arm_cannot_be_replayed_and_replay_says_why() -> None:
    rc = _rig_client()
    rig = load_rig(ROOT / "configs" / "aloha.toml")
    one = _stems(rc.side_joints(rig, "follower", ["left_follower"]))
    assert one[0] == "waist"
    with pytest.raises(DatasetError, match="does not say which follower"):
        _pairs_of(rig, one)


def test_a_joint_of_another_rig_is_refused() -> None:
    rig = load_rig(ROOT / "configs" / "aloha.toml")
    with pytest.raises(DatasetError, match=r"shoulder_pan\.pos is no joint"):
        _pairs_of(rig, ["shoulder_pan", "shoulder_lift"])
