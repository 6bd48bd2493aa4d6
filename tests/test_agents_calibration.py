"""Calibration against the emulator through the real dynamixel-sdk: offsets and directions are
found, the file is written beside the config, staleness and multi-turn wrap are handled."""

import math
import shutil
from pathlib import Path

import msgspec
import numpy as np
import pytest

from agents.calibration import (
    calibrated_bus_config,
    calibration_path,
    check_calibration,
    is_emulated_port,
    load_calibration,
    save_calibration,
    unwrap_offsets,
    wrap_rad,
)
from agents.calibration_cli import CalibrateOptions, interactive_calibration, main, scripted_calibration
from agents.config import load_rig
from agents.dynamixel.bus import DynamixelBus
from agents.errors import ConfigError
from agents.sim.from_config import build_emulator

CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.fixture
def rig(tmp_path):
    """The OMX rig from a copy of its config, so calibration files land in tmp_path."""
    shutil.copy(CONFIGS / "openmanipulator_x.toml", tmp_path / "openmanipulator_x.toml")
    (tmp_path / "urdf").symlink_to(CONFIGS / "urdf")
    return load_rig(tmp_path / "openmanipulator_x.toml")


def test_offsets_and_directions_are_found_and_saved_beside_the_config(rig, tmp_path, capsys):
    emu = build_emulator(rig, "follower", clock="manual")
    emu.write_register(13, "drive_mode", 1)  # joint3's motor mounted the other way round
    mount = np.array([0.3, -0.2, 0.1, 0.0, 0.05])  # horns off by these angles in the zero pose
    with emu:
        cal = scripted_calibration(rig, "follower", "zero", True, emulator=emu, world_q_rad=mount)
    path = save_calibration(calibration_path(rig, "follower"), cal)
    assert path == tmp_path / "openmanipulator_x.calibration" / "follower.toml"
    signs = [j.sign for j in cal.joints]
    assert signs == [1, 1, -1, 1, 1]
    # joint3 reversed: the motor reads -0.1 where the joint is at 0, so its offset is -0.1.
    assert [j.offset_rad for j in cal.joints] == pytest.approx([0.3, -0.2, -0.1, 0.0, 0.05], abs=2e-3)
    assert [j.model_number for j in cal.joints] == [1020] * 5 and cal.joints[2].drive_mode == 1
    assert cal.joints[0].range_min_rad == pytest.approx(-3.1, abs=2e-3)
    assert cal.joints[3].range_max_rad == pytest.approx(1.97, abs=2e-3)
    again = load_calibration(path)
    assert again == cal and check_calibration(rig, "follower") == pytest.approx([0.3, -0.2, -0.1, 0.0, 0.05], abs=2e-3)
    assert "q = sign * (motor_rad - offset_rad)" in path.read_text()


def test_missing_calibration_names_the_command(rig):
    with pytest.raises(ConfigError) as info:
        check_calibration(rig, "leader")
    msg = str(info.value)
    assert "not calibrated" in msg and f"igbt calibrate --config {rig.path} --arm leader" in msg


def test_changed_ids_make_the_calibration_stale(rig, tmp_path):
    with build_emulator(rig, "leader", clock="manual") as emu:
        save_calibration(
            calibration_path(rig, "leader"), scripted_calibration(rig, "leader", "zero", False, emulator=emu)
        )
    text = (tmp_path / "openmanipulator_x.toml").read_text().replace("dxl_id = 15", "dxl_id = 25", 1)
    (tmp_path / "openmanipulator_x.toml").write_text(text)
    with pytest.raises(ConfigError) as info:
        check_calibration(load_rig(tmp_path / "openmanipulator_x.toml"), "leader")
    assert "stale" in str(info.value) and "gripper:15" in str(info.value) and "gripper:25" in str(info.value)
    assert "igbt calibrate" in str(info.value)


def test_agent_bus_config_is_calibrated_and_unwrapped_and_homing_changes_are_caught(rig):
    emu = build_emulator(rig, "follower", clock="manual")
    mount = np.array([0.3, -0.2, 0.1, 0.0, 0.05])
    with emu:
        save_calibration(
            calibration_path(rig, "follower"),
            scripted_calibration(rig, "follower", "zero", False, emulator=emu, world_q_rad=mount),
        )
        # The pty is recognised as emulated: no calibration applies there ...
        bus_cfg = msgspec.structs.replace(rig.arm("follower").bus, port=emu.port_path)
        assert is_emulated_port(emu.port_path) and calibrated_bus_config(rig, "follower", bus_cfg) is bus_cfg
        # ... and the hardware path, forced, reads the joints right from a pose one turn away.
        pose = np.array([0.2, 0.4, -0.3, 0.5, -0.2])
        q_world = pose + mount
        q_world[0] += 2 * math.pi  # joint1 wound one full turn (multi-turn in mode 5)
        with emu._lock:
            emu.world.reset(q_world)
        cfg = calibrated_bus_config(rig, "follower", bus_cfg, emulated=False)
        with DynamixelBus(cfg) as bus:
            assert bus.read().q_rad == pytest.approx(pose, abs=3e-3)
        emu.write_register(12, "homing_offset", 100)  # another tool moved joint2's zero
        with pytest.raises(ConfigError, match=r"stale for joint 'joint2'.*Homing Offset is 100"):
            calibrated_bus_config(rig, "follower", bus_cfg, emulated=False)


def test_unwrap_picks_the_turn_inside_the_limits():
    off = wrap_rad(np.array([3.0, -3.0, 0.5]))
    motor = np.array([3.0 + 0.2 - 2 * math.pi, -3.0 - 0.2 + 4 * math.pi, 0.5 - 1.0])
    got = unwrap_offsets(off, np.array([1.0, 1.0, -1.0]), motor, np.array([-1.0] * 3), np.array([1.0] * 3))
    q = np.array([1.0, 1.0, -1.0]) * (motor - got)
    assert q == pytest.approx([0.2, -0.2, 1.0])


def test_interactive_procedure_with_scripted_answers(rig):
    """The real-arm dialogue, with the 'operator' turning the emulated joints between prompts."""
    emu = build_emulator(rig, "leader", clock="manual")
    with emu:
        steps = iter(range(100))
        q = np.zeros(5)
        prompts = []

        def operator(prompt: str) -> str:
            prompts.append(prompt)
            k = next(steps)
            if "POSITIVE" in prompt:
                j = (k - 1) // 2
                q[:] = 0.0
                q[j] = 0.2
            else:
                q[:] = 0.0
            with emu._lock:
                emu.world.reset(q.copy())
            return ""

        cal = interactive_calibration(rig, "leader", emu.port_path, "zero", False, ask=operator, say=lambda m: None)
    assert [j.sign for j in cal.joints] == [1] * 5 and cal.method == "interactive"
    assert "zero pose" in prompts[0] and sum("POSITIVE" in p for p in prompts) == 5


def test_cli_main_scripted_writes_the_file(rig, tmp_path):
    out = tmp_path / "x" / "leader.toml"
    said = []
    assert main(CalibrateOptions(config=rig.path, arm="leader", sim=True, out=str(out)), say=said.append) == 0
    assert out.is_file() and load_calibration(out).arm == "leader"
    assert any("emulated arms do not need it" in s for s in said)
