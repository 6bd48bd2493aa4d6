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


JOINT_A = '{ name = "a", dxl_id = 1, model = "XM430-W350", min_rad = -2.0, max_rad = 2.0 }'
JOINT_B = '{{ name = "b", dxl_id = {id}, model = "XM430-W350", min_rad = -2.0, max_rad = 2.0 }}'
BASE = """
name = "t"
[arms.leader]
role = "leader"
[arms.leader.bus]
port = "/dev/null"
joints = [{ name = "a", dxl_id = 1, model = "XM430-W350", min_rad = -2.0, max_rad = 2.0 }]
[arms.follower]
role = "follower"
[arms.follower.bus]
port = "/dev/null"
joints = [{ name = "a", dxl_id = 1, model = "XM430-W350", min_rad = -2.0, max_rad = 2.0 }]
[[pairs]]
leader = "leader"
follower = "follower"
feedforward = false
"""


def test_base_config_is_valid(tmp_path):
    rig = load_rig(write(tmp_path, BASE))
    assert rig.arms["leader"].rate_hz == 500.0 and rig.coordinator.mode == "igbt"


@pytest.mark.parametrize(
    "change, expect",
    [
        (('name = "t"', 'name = "t"\ncolour = 1'), "unknown field `colour`"),
        (("dxl_id = 1, model", 'dxl_id = "1", model'), "$.arms.leader.bus.joints[0].dxl_id"),
        (('role = "leader"', 'role = "boss"'), "$.arms.leader.role"),
        (('role = "leader"', 'role = "leader"\nbase = { xyz_m = [0.0, 0.5] }'), "$.arms.leader.base.xyz_m"),
        (
            ('role = "leader"', 'role = "leader"\nbase = { xyz_m = [0.0, 0.5, 0.0], yaw_deg = nan }'),
            "must be finite numbers",
        ),
        (("feedforward = false", "feedforward = false\nalpha = [1.0, 2.0]"), "pairs[0].alpha: 2 values for 1 joints"),
        (("feedforward = false", "feedforward = true"), "pairs[0].feedforward"),
        (('leader = "leader"\nfollower', 'leader = "follower"\nfollower'), "pairs[0].leader"),
        (
            (f"joints = [{JOINT_A}]\n[[pairs]]", f"joints = [{JOINT_A}, {JOINT_B.format(id=2)}]\n[[pairs]]"),
            "has 1 joints but follower",
        ),
        (
            (
                f"joints = [{JOINT_A}]\n[arms.follower]",
                f"joints = [{JOINT_A}, {JOINT_B.format(id=1)}]\n[arms.follower]",
            ),
            "used by more than one joint",
        ),
    ],
)
def test_errors_name_the_key(tmp_path, change, expect):
    old, new = change
    assert old in BASE
    with pytest.raises(ConfigError) as exc:
        load_rig(write(tmp_path, BASE.replace(old, new, 1)))
    assert expect in str(exc.value) and "rig.toml" in str(exc.value)


def test_missing_file_lists_the_shipped_rigs(tmp_path):
    with pytest.raises(ConfigError, match=r"shipped rigs: .*xm430_pair"):
        load_rig(tmp_path / "nope.toml")


def test_missing_urdf_names_the_path(tmp_path):
    text = BASE.replace('role = "follower"', 'role = "follower"\nurdf = "urdf/none.urdf"')
    with pytest.raises(ConfigError, match=r"arms\.follower\.urdf: 'urdf/none\.urdf' does not exist"):
        load_rig(write(tmp_path, text))


def _in_follower(line: str) -> tuple[str, str]:
    return ('role = "follower"', f'role = "follower"\n{line}')


def _appended(table: str) -> tuple[str, str]:
    return ("feedforward = false", f"feedforward = false\n{table}")


# Values that used to load and then made the rig unsafe or killed a process (issue 13): each is
# refused at load, in one line naming the file, the key, the value and the allowed range.
@pytest.mark.parametrize(
    "change, key, value, allowed",
    [
        (_in_follower("ramp_speed_rad_s = -1"), "$.arms.follower.ramp_speed_rad_s", "got -1", "(0, 5]"),
        (_in_follower("ramp_speed_rad_s = nan"), "$.arms.follower.ramp_speed_rad_s", "got nan", "(0, 5]"),
        (
            _in_follower("ramp_speed_rad_s = 3.0\nmax_speed_rad_s = 2.0"),
            "arms.follower.ramp_speed_rad_s",
            "3.0",
            "(0, 2]",
        ),
        (_in_follower("max_speed_rad_s = 0"), "$.arms.follower.max_speed_rad_s", "got 0", "(0, 20]"),
        (_in_follower("max_speed_rad_s = 1e9"), "$.arms.follower.max_speed_rad_s", "got 1000000000.0", "(0, 20]"),
        (_in_follower("max_ramp_rad = -1.0"), "$.arms.follower.max_ramp_rad", "got -1.0", "(0, 6.28319]"),
        (_in_follower("start_tolerance_rad = -0.1"), "$.arms.follower.start_tolerance_rad", "got -0.1", "(0, 0.5]"),
        (
            _in_follower("start_tolerance_rad = 0.4\nmax_ramp_rad = 0.3"),
            "arms.follower.start_tolerance_rad",
            "0.4",
            "(0, 0.3)",
        ),
        (_in_follower("deadman_ms = 0"), "$.arms.follower.deadman_ms", "got 0", "(0, 5000]"),
        (_in_follower("rate_hz = 100.0\ndeadman_ms = 10.0"), "arms.follower.deadman_ms", "10.0", "[20, 5000]"),
        (_appended("[coordinator]\nstale_ms = 2.0"), "coordinator.stale_ms", "2.0", "[4, 5000]"),
        (_in_follower("max_step_rad = 10.0"), "$.arms.follower.max_step_rad", "got 10.0", "(0, 3.14159]"),
        (_in_follower("rate_hz = 0"), "$.arms.follower.rate_hz", "got 0", "[1, 2000]"),
        (_in_follower("park_time_s = -2"), "$.arms.follower.park_time_s", "got -2", "(0, 60]"),
        (_in_follower('on_exit = "park"\npark_q_rad = [3.0]'), "arms.follower.park_q_rad[0]", "3.0", "[-2, 2]"),
        (_in_follower("sim = { edge_rate_hz = 0 }"), "$.arms.follower.sim.edge_rate_hz", "got 0", "[10, 20000]"),
        (
            _in_follower("sim = { operator = { torque_n_m = [1e9] } }"),
            "$.arms.follower.sim.operator.torque_n_m[0]",
            "got 1000000000.0",
            "[-50, 50]",
        ),
        (_appended("alpha = [1e9]"), "$.pairs[0].alpha[0]", "got 1000000000.0", "[-1000, 1000]"),
        (_appended("beta = [1e-300]"), "pairs[0].beta[0]", "1e-300", "0.001 <= |beta| <= 1000"),
        (_appended("beta = [-2e3]"), "$.pairs[0].beta[0]", "got -2000.0", "[-1000, 1000]"),
        (_appended("[coordinator]\nstatus_rate_hz = 0"), "$.coordinator.status_rate_hz", "got 0", "[1, 1000]"),
        (_appended("[coordinator]\nrate_hz = 0"), "$.coordinator.rate_hz", "got 0", "[10, 5000]"),
        (_appended("[coordinator]\nstale_ms = -1"), "$.coordinator.stale_ms", "got -1", "(0, 5000]"),
        (_appended("[coordinator]\nmax_feedforward_a = 0"), "$.coordinator.max_feedforward_a", "got 0", "(0, 20]"),
        (_appended("[recording]\nepisode_time_s = 0"), "$.recording.episode_time_s", "got 0", "(0, 86400]"),
        (_appended("[recording]\nreset_time_s = -1"), "$.recording.reset_time_s", "got -1", "[0, 3600]"),
        (_appended("[recording]\nnice = 40"), "$.recording.nice", "got 40", "[0, 19]"),
        (_appended("[recording]\nfps = 0"), "$.recording.fps", "got 0", "[1, 1000]"),
        (_appended("[cameras.c]\nwidth_px = 0"), "$.cameras.c.width_px", "got 0", "[16, 4096]"),
        (_appended("[cameras.c]\nfov_deg = 180"), "$.cameras.c.fov_deg", "got 180", "[1, 170]"),
        (_appended("[cameras.c]\neye_m = [0.0, 0.0, 1e9]"), "$.cameras.c.eye_m[2]", "got 1000000000.0", "[-100, 100]"),
        (
            ('port = "/dev/null"', 'port = "/dev/null"\nbaud_rate_bps = 12345'),
            "$.arms.leader.bus",
            "baud_rate_bps=12345",
            "one of 9600, 57600",
        ),
        (
            ('port = "/dev/null"', 'port = "/dev/null"\nerror_budget = { window_s = 0 }'),
            "$.arms.leader.bus.error_budget.window_s",
            "got 0",
            "(0, 60]",
        ),
        (
            ('port = "/dev/null"', 'port = "/dev/null"\nping_retries = -1'),
            "$.arms.leader.bus.ping_retries",
            "got -1",
            "[0, 20]",
        ),
        (
            (
                "min_rad = -2.0, max_rad = 2.0 }]\n[arms.follower]",
                "min_rad = -100.0, max_rad = 2.0 }]\n[arms.follower]",
            ),
            "$.arms.leader.bus.joints[0].min_rad",
            "got -100.0",
            "[-6.28319, 6.28319]",
        ),
    ],
)
def test_unsafe_values_are_refused_with_key_value_and_range(tmp_path, change, key, value, allowed):
    old, new = change
    assert old in BASE
    with pytest.raises(ConfigError) as exc:
        load_rig(write(tmp_path, BASE.replace(old, new, 1)))
    msg = str(exc.value)
    assert "\n" not in msg and "rig.toml" in msg, msg
    assert key in msg and value in msg and allowed in msg, msg


def test_alpha_and_beta_bounds_are_the_wire_bounds():
    """The config refuses what a ControlRequest could not carry (agents/messages.py)."""
    from agents import config, messages

    assert config.SCALE_MIN is messages.SCALE_MIN and config.SCALE_MAX is messages.SCALE_MAX


def test_every_joint_needs_explicit_limits(tmp_path):
    text = BASE.replace(JOINT_A, '{ name = "a", dxl_id = 1, model = "XM430-W350", max_rad = 2.0 }', 1)
    with pytest.raises(ConfigError) as exc:
        load_rig(write(tmp_path, text))
    msg = str(exc.value)
    assert "rig.toml: arms.leader.bus.joints[0]: joint 'a' has no min_rad" in msg and "min_rad = -2.5" in msg, msg


@pytest.mark.parametrize("name", ["", "a/b", "rig*", "my rig"])
def test_a_rig_name_that_cannot_be_a_key_is_refused(tmp_path, name):
    with pytest.raises(ConfigError, match=r"rig.toml: name: .*a rig name is part of every key"):
        load_rig(write(tmp_path, BASE.replace('name = "t"', f'name = "{name}"', 1)))
