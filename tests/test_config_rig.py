"""Rig configs: the shipped ones load, and every error names the file and the key."""

from pathlib import Path

import pytest

from agents.config import load_rig
from agents.errors import ConfigError

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.mark.parametrize("path", sorted(CONFIGS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_configs_load(path):
    rig = load_rig(path)
    assert rig.pairs and all(p.leader in rig.arms and p.follower in rig.arms for p in rig.pairs)


def write(tmp_path, text):
    p = tmp_path / "rig.toml"
    p.write_text(text)
    return p


BASE = """
name = "t"
[arms.leader]
role = "leader"
[arms.leader.bus]
port = "/dev/null"
joints = [{ name = "a", dxl_id = 1, model = "XM430-W350" }]
[arms.follower]
role = "follower"
[arms.follower.bus]
port = "/dev/null"
joints = [{ name = "a", dxl_id = 1, model = "XM430-W350" }]
[[pairs]]
leader = "leader"
follower = "follower"
feedforward = false
"""


def test_base_config_is_valid(tmp_path):
    rig = load_rig(write(tmp_path, BASE))
    assert rig.arms["leader"].rate_hz == 500.0 and rig.coordinator.mode == "igbt"


@pytest.mark.parametrize("change, expect", [
    (("name = \"t\"", "name = \"t\"\ncolour = 1"), "unknown field `colour`"),
    (("dxl_id = 1, model", "dxl_id = \"1\", model"), "$.arms.leader.bus.joints[0].dxl_id"),
    (("role = \"leader\"", "role = \"boss\""), "$.arms.leader.role"),
    (("role = \"leader\"", "role = \"leader\"\nbase = { xyz_m = [0.0, 0.5] }"), "$.arms.leader.base.xyz_m"),
    (("role = \"leader\"", "role = \"leader\"\nbase = { xyz_m = [0.0, 0.5, 0.0], yaw_deg = nan }"),
     "must be finite numbers"),
    (("feedforward = false", "feedforward = false\nalpha = [1.0, 2.0]"), "pairs[0].alpha: 2 values for 1 joints"),
    (("feedforward = false", "feedforward = true"), "pairs[0].feedforward"),
    (("leader = \"leader\"\nfollower", "leader = \"follower\"\nfollower"), "pairs[0].leader"),
    (("joints = [{ name = \"a\", dxl_id = 1, model = \"XM430-W350\" }]\n[[pairs]]",
      "joints = [{ name = \"a\", dxl_id = 1, model = \"XM430-W350\" }, { name = \"b\", dxl_id = 2, "
      "model = \"XM430-W350\" }]\n[[pairs]]"), "has 1 joints but follower"),
    (("joints = [{ name = \"a\", dxl_id = 1, model = \"XM430-W350\" }]\n[arms.follower]",
      "joints = [{ name = \"a\", dxl_id = 1, model = \"XM430-W350\" }, { name = \"b\", dxl_id = 1, "
      "model = \"XM430-W350\" }]\n[arms.follower]"), "used by more than one joint"),
])
def test_errors_name_the_key(tmp_path, change, expect):
    old, new = change
    assert old in BASE
    with pytest.raises(ConfigError) as exc:
        load_rig(write(tmp_path, BASE.replace(old, new, 1)))
    assert expect in str(exc.value) and "rig.toml" in str(exc.value)


def test_missing_file_lists_the_shipped_rigs(tmp_path):
    with pytest.raises(ConfigError, match="shipped rigs: .*xm430_pair"):
        load_rig(tmp_path / "nope.toml")


def test_missing_urdf_names_the_path(tmp_path):
    text = BASE.replace("role = \"follower\"", "role = \"follower\"\nurdf = \"urdf/none.urdf\"")
    with pytest.raises(ConfigError, match="arms.follower.urdf: 'urdf/none.urdf' does not exist"):
        load_rig(write(tmp_path, text))
