"""The shipped rigs pass every config check, and each kind of config error says the file,
the key, the bad value and what is valid (agents.config and agents.config_checks)."""

import math
from pathlib import Path

import pytest

from agents.config import check_rig, load_rig
from agents.config_checks import urdf_joint_names
from agents.errors import ConfigError
from server.gravity import default_alpha

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
RIGS = ("xm430_pair", "openmanipulator_x", "aloha", "koch")


@pytest.mark.parametrize("name", RIGS)
def test_shipped_rig_passes_every_check(name):
    rig = check_rig(load_rig(CONFIGS / f"{name}.toml"))
    for arm in rig.arms.values():
        if arm.urdf:
            assert [j.name for j in arm.bus.joints] == urdf_joint_names(rig.resolve(arm.urdf))


def test_unlike_motors_get_the_torque_ratio_alpha():
    aloha = load_rig(CONFIGS / "aloha.toml")
    lead, foll = aloha.arm("left_leader"), aloha.arm("left_follower")
    alpha = default_alpha([j.model for j in lead.bus.joints], [j.model for j in foll.bus.joints])
    # XM430-W350 / XM540-W270 = 2.3 A / 4.4 A; XL430-W250 / XM430-W350 = 1.3 A / 2.3 A.
    assert alpha == pytest.approx([2.3 / 4.4] * 3 + [1.3 / 2.3, 2.3 / 4.4, 1.3 / 2.3, 1.3 / 2.3])
    koch = load_rig(CONFIGS / "koch.toml")
    alpha = default_alpha(
        [j.model for j in koch.arm("leader").bus.joints], [j.model for j in koch.arm("follower").bus.joints]
    )
    assert alpha == pytest.approx([1.47 / 1.3] * 2 + [1.0] * 4)


def _variant(tmp_path, old, new, rig="openmanipulator_x"):
    text = (CONFIGS / f"{rig}.toml").read_text()
    assert old in text, old
    path = tmp_path / f"{rig}.toml"
    path.write_text(text.replace(old, new, 1))
    (tmp_path / "urdf").symlink_to(CONFIGS / "urdf")
    return path


def _error(path) -> str:
    with pytest.raises(ConfigError) as info:
        check_rig(load_rig(path))
    return str(info.value)


def test_unknown_key_names_file_and_field(tmp_path):
    path = _variant(tmp_path, "stale_ms = 50.0", "stale_ms = 50.0\nstale_s = 0.05", rig="xm430_pair")
    msg = _error(path)
    assert str(path) in msg and "unknown field `stale_s`" in msg


def test_unknown_key_at_the_top_of_an_arm_gets_its_location_and_the_valid_keys():
    """load_rig decodes each arm on its own; for a key at the top of the arm table msgspec gives no
    location. describe_decode_error (for agents.config.load_rig) adds it and lists the valid keys."""
    import msgspec

    from agents.config import ArmConfig
    from agents.config_checks import describe_decode_error

    with pytest.raises(msgspec.ValidationError) as info:
        msgspec.convert(
            {
                "role": "leader",
                "bus": {"port": "p", "joints": [{"name": "a", "dxl_id": 1, "model": "XM430-W350"}]},
                "rate_khz": 0.2,
            },
            ArmConfig,
        )
    msg = describe_decode_error(info.value, "$.arms.leader", ArmConfig)
    assert "unknown field `rate_khz`" in msg and "at `$.arms.leader`" in msg and "rate_hz" in msg
    with pytest.raises(msgspec.ValidationError) as info:
        msgspec.convert(
            {"role": "leader", "bus": {"port": "p", "joints": [{"name": "a", "dxl_id": "1", "model": "XM430-W350"}]}},
            ArmConfig,
        )
    assert "at `$.arms.leader.bus.joints[0].dxl_id`" in describe_decode_error(info.value, "$.arms.leader", ArmConfig)


def test_wrong_type_names_file_key_and_expected_type(tmp_path):
    path = _variant(tmp_path, "dxl_id = 11,", 'dxl_id = "eleven",')
    msg = _error(path)
    assert str(path) in msg and "$.arms.leader.bus.joints[0].dxl_id" in msg and "Expected `int`, got `str`" in msg


def test_duplicate_id_names_file_arm_and_id(tmp_path):
    path = _variant(tmp_path, "dxl_id = 12,", "dxl_id = 11,")
    msg = _error(path)
    assert str(path) in msg and "$.arms.leader.bus" in msg and "[11]" in msg and "own ID" in msg


def test_joint_count_mismatch_names_both_arms(tmp_path):
    path = _variant(
        tmp_path,
        '  { name = "gripper", dxl_id = 15, model = "XM430-W350", min_rad = -1.52, max_rad = 0.92 },\n'
        "]\n\n[arms.leader.sim]",
        "]\n\n[arms.leader.sim]",
    )
    msg = _error(path)
    assert str(path) in msg and "pairs[0]" in msg and "4 joints" in msg and "5" in msg


def test_missing_urdf_joint_names_joint_and_lists_the_urdf_joints(tmp_path):
    path = _variant(tmp_path, '{ name = "joint3", dxl_id = 13', '{ name = "elbow", dxl_id = 13')
    msg = _error(path)
    assert str(path) in msg and "arms.leader.bus.joints[2].name" in msg and "'elbow'" in msg
    assert "joint1, joint2, joint3, joint4, gripper" in msg


def test_unknown_model_lists_the_known_models(tmp_path):
    path = _variant(tmp_path, 'dxl_id = 13, model = "XM430-W350"', 'dxl_id = 13, model = "XM430-W999"')
    msg = _error(path)
    assert str(path) in msg and "arms.leader.bus.joints[2].model" in msg and "'XM430-W999'" in msg
    assert "XM540-W270" in msg and "XL330-M077" in msg


def test_sim_list_of_wrong_length_says_how_many_joints(tmp_path):
    path = _variant(tmp_path, "armature_kg_m2 = 4.0e-4", "armature_kg_m2 = [4.0e-4, 4.0e-4]")
    msg = _error(path)
    assert str(path) in msg and "arms.leader.sim.urdf_arm.armature_kg_m2" in msg and "2 values" in msg
    assert "5 movable joints" in msg


# Joints whose config frame is not the URDF's: ALOHA's grippers are calibrated closed = 0 on both
# arms (docs/rigs.md, "Grippers"), the URDFs keep the servo angles Interbotix publishes.
OTHER_FRAME = {("aloha", "gripper")}


@pytest.mark.parametrize("name", RIGS)
def test_every_joint_has_explicit_limits_inside_its_urdf(name):
    """No shipped arm falls back on JointConfig's +-pi: every joint says min_rad and max_rad in the
    file (load_rig insists), and they lie inside the URDF's limits where the URDF has them."""
    import tomllib

    from agents.config_checks import urdf_joint_limits

    raw = tomllib.loads((CONFIGS / f"{name}.toml").read_text())
    rig = load_rig(CONFIGS / f"{name}.toml")
    for arm_name, arm in rig.arms.items():
        for table in raw["arms"][arm_name]["bus"]["joints"]:
            assert "min_rad" in table and "max_rad" in table, (arm_name, table)
        limits = urdf_joint_limits(rig.resolve(arm.urdf)) if arm.urdf else {}
        for j in arm.bus.joints:
            assert -math.pi <= j.min_rad < j.max_rad <= math.pi, (arm_name, j.name)
            lo, hi = limits.get(j.name, (None, None))
            if (name, j.name) in OTHER_FRAME:
                assert lo is not None and hi is not None and j.max_rad - j.min_rad <= hi - lo + 0.05, (arm_name, j)
                continue
            assert lo is None or j.min_rad >= lo - 1e-6, (arm_name, j.name, j.min_rad, lo)
            assert hi is None or j.max_rad <= hi + 1e-6, (arm_name, j.name, j.max_rad, hi)


@pytest.mark.parametrize("name", RIGS)
def test_every_arm_sets_its_speed_limit(name):
    """Each shipped arm sets max_speed_rad_s itself, and a ramp is slower than it."""
    import tomllib

    raw = tomllib.loads((CONFIGS / f"{name}.toml").read_text())
    rig = load_rig(CONFIGS / f"{name}.toml")
    for arm_name, arm in rig.arms.items():
        assert "max_speed_rad_s" in raw["arms"][arm_name], arm_name
        assert 0 < arm.ramp_speed_rad_s <= arm.max_speed_rad_s <= 10.0, arm_name
