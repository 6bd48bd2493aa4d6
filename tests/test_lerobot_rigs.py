"""LeRobot 0.4.4's own CLIs on the shipped koch rig and the bimanual ALOHA rig, through the igbt plugin.

Each command runs as a user types it (`.venv-lerobot/bin/lerobot-record ...`) against a whole
emulated rig (tests/support/rig_runner.py: router, coordinator, agents, emulated buses).

In the suite (one smoke, about 70 s here): on koch, the emulated hand swings the leader's
shoulder_pan while `lerobot-record` records one 2 s episode with a LeRobot OpenCV camera on a named
pipe (tests/support/camera_feed.py, no camera hardware); `igbt dataset info` reads the dataset and
`igbt replay --drive` drives the emulated follower along it (the coordinator stopped first).

The rest of the matrix (`make lerobot-rigs`, IGBT_LEROBOT_RIGS=all): `lerobot-teleoperate` on koch,
and on ALOHA both followers as one LeRobot robot and both leaders as one teleoperator
(`--robot.arms=[left_follower,right_follower]`, `--teleop.arms=[left_leader,right_leader]`):
`lerobot-teleoperate`, `lerobot-record` (the actions and observations pair by name, no processor),
`igbt dataset info` and `igbt replay` reading the episode.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from camera_feed import CameraFeed
from rig_runner import RigRun, free_tcp_port

ROOT = Path(__file__).resolve().parents[1]
LEROBOT_BIN = ROOT / ".venv-lerobot" / "bin"
KOCH = ROOT / "configs" / "koch.toml"
ALOHA = ROOT / "configs" / "aloha.toml"
FULL = os.environ.get("IGBT_LEROBOT_RIGS") == "all"
CAM_W, CAM_H, FPS = 128, 96, 30
SWING_RAD = 0.35

pytestmark = [
    pytest.mark.slow,
    pytest.mark.system,
    pytest.mark.skipif(
        not (LEROBOT_BIN / "python").exists(),
        reason=f"{LEROBOT_BIN / 'python'} is missing: `make test` builds .venv-lerobot (or `make lerobot-venv`)",
    ),
]
full_matrix = pytest.mark.skipif(not FULL, reason="the full koch/aloha matrix: `make lerobot-rigs`")


def _run(cmd: list[str], tmp: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    """A LeRobot CLI, niced: its imports take a core for ~15 s, and on 2 cores that starves the
    emulated buses (which stand for hardware) into bus faults, ALOHA's eight processes first."""
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf-home"), "HF_LEROBOT_HOME": str(tmp / "lr")}
    proc = subprocess.run(
        ["nice", "-n", "10", *cmd], capture_output=True, text=True, env=env, timeout=timeout, cwd=tmp, check=False
    )
    assert proc.returncode == 0, f"{cmd[0]} exited {proc.returncode}:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


def _igbt(*args: str, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(
        [sys.executable, "-m", "server.cli", *args], capture_output=True, text=True, timeout=timeout, cwd=ROOT
    )
    assert proc.returncode == 0, f"igbt {' '.join(args)} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    return proc


def _plugin_flags(config: Path, endpoint: str, robot_arms: str = "", teleop_arms: str = "") -> list[str]:
    flags = [
        "--robot.type=igbt_follower",
        f"--robot.rig_config={config}",
        f"--robot.endpoint={endpoint}",
        "--robot.connect_timeout_s=60",
        "--teleop.type=igbt_leader",
        f"--teleop.rig_config={config}",
        f"--teleop.endpoint={endpoint}",
        "--teleop.connect_timeout_s=60",
    ]
    if robot_arms:
        flags.append(f"--robot.arms={robot_arms}")
    if teleop_arms:
        flags.append(f"--teleop.arms={teleop_arms}")
    return flags


def _record(flags: list[str], root: Path, tmp: Path) -> dict:
    _run(
        [
            str(LEROBOT_BIN / "lerobot-record"),
            *flags,
            "--dataset.repo_id=local/igbt_rig",
            f"--dataset.root={root}",
            "--dataset.single_task=swing the shoulder",
            f"--dataset.fps={FPS}",
            "--dataset.num_episodes=1",
            "--dataset.episode_time_s=2",
            "--dataset.reset_time_s=0",
            "--dataset.push_to_hub=false",
            "--play_sounds=false",
        ],
        tmp,
    )
    return json.loads((root / "meta" / "info.json").read_text())


def _teleoperate(flags: list[str], tmp: Path) -> tuple[list[str], str]:
    """LeRobot's loop lines (one per iteration, against the rig) and its whole output."""
    proc = _run([str(LEROBOT_BIN / "lerobot-teleoperate"), *flags, f"--fps={FPS}", "--teleop_time_s=2"], tmp)
    text = (proc.stdout + proc.stderr).replace("\x1b[1A", "\n")
    return [line for line in text.splitlines() if "Teleop loop time" in line], text


class Swing:
    """The emulated hand swings one leader joint around its start (sine, 0.5 Hz) until stopped."""

    def __init__(self, rig: RigRun, arm: str, joint: int, stiffness: float, max_torque_n_m: float) -> None:
        self.rig, self.arm, self.joint = rig, arm, joint
        self.stiffness, self.max_torque_n_m = stiffness, max_torque_n_m
        self.q0 = list(rig.observer.states[arm].q_rad)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        n, t0 = len(self.q0), time.monotonic()
        while not self._stop.wait(0.03):
            q = list(self.q0)
            q[self.joint] += SWING_RAD * math.sin(2 * math.pi * 0.5 * (time.monotonic() - t0))
            stiff = [0.0] * n
            stiff[self.joint] = self.stiffness
            self.rig.observer.push(
                self.arm,
                [0.0] * n,
                hold_q_rad=q,
                stiffness_n_m_per_rad=stiff,
                damping_n_m_s_per_rad=[0.1] * n,
                max_torque_n_m=[self.max_torque_n_m] * n,
            )

    def __enter__(self) -> Swing:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(5)
        n = len(self.q0)
        self.rig.observer.push(self.arm, [0.0] * n)  # let go


@pytest.fixture(scope="class")
def koch():
    with RigRun(KOCH, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True) as run:
        yield run


class TestKoch:
    """One koch rig for these tests (torn down before ALOHA starts: one rig at a time)."""

    @full_matrix
    def test_koch_lerobot_teleoperate(self, koch: RigRun, tmp_path: Path) -> None:
        loops, text = _teleoperate(_plugin_flags(KOCH, koch.endpoint), tmp_path)
        assert len(loops) >= 20, text[-3000:]
        assert f"'rig_config': '{KOCH}'" in text

    def test_koch_record_with_a_lerobot_camera_then_igbt_replay_drives_it(self, koch: RigRun, tmp_path: Path) -> None:
        root = tmp_path / "koch_ds"
        feed = CameraFeed(tmp_path / "front.y4m", CAM_W, CAM_H, FPS).start()
        cameras = (
            f"--robot.cameras={{front: {{type: opencv, index_or_path: {feed.path}, "
            f"width: {CAM_W}, height: {CAM_H}, fps: {FPS}}}}}"
        )
        try:
            with Swing(koch, "leader", 0, 3.0, 0.15):
                info = _record([*_plugin_flags(KOCH, koch.endpoint), cameras], root, tmp_path)
        finally:
            feed.stop()
        joints = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]
        feats = info["features"]
        assert info["robot_type"] == "igbt_follower" and info["total_episodes"] == 1
        assert feats["action"]["names"] == [f"{j}.pos" for j in joints]
        assert feats["observation.state"]["names"] == [
            f"{j}.{q}" for j in joints for q in ("pos", "vel", "cur", "gate")
        ]
        # LeRobot's own camera, on the pipe: a video feature of the configured shape, fed frames.
        assert feats["observation.images.front"]["dtype"] == "video"
        assert feats["observation.images.front"]["shape"] == [CAM_H, CAM_W, 3]
        assert feed.frames > info["total_frames"] > 20

        out = _igbt("dataset", "info", str(root)).stdout
        assert "robot type  igbt_follower" in out and "observation.images.front" in out

        # The recorded swing: igbt_leader's action is the follower's goal (beta * leader).
        sys.path.insert(0, str(ROOT))
        from server.recording.reader import open_dataset

        frames = open_dataset(root).frames(0)
        action = np.asarray(frames["action"], dtype=float)
        pan = action[:, 0]
        assert np.ptp(pan) > 0.2, f"the leader's swing is not in the episode: {pan}"

        # igbt replay --drive needs the follower's agent alone: stop the coordinator, keep the rest.
        koch.child("coordinator").stop()
        follower = koch.observer.history["follower"]
        before = len(follower)
        replay = _igbt(
            "replay",
            "--dataset",
            str(root),
            "--config",
            str(KOCH),
            "--drive",
            "--no-ui",
            "--connect",
            koch.endpoint,
        )
        text = replay.stdout + replay.stderr
        assert "drive episode done" in text, text
        driven = np.asarray([s.q_rad[0] for s in follower[before:]])
        # The follower went through the recorded swing's extremes and ended at its last goal.
        assert driven.max() > pan.max() - 0.1 and driven.min() < pan.min() + 0.1, (pan.min(), pan.max(), driven)
        last = np.asarray(koch.observer.states["follower"].q_rad)
        assert np.max(np.abs(last - action[-1])) < 0.1, (last, action[-1])


@pytest.fixture(scope="class")
def aloha():
    with RigRun(ALOHA, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True) as run:
        yield run


ALOHA_ARMS = ("[left_follower,right_follower]", "[left_leader,right_leader]")


class TestAloha:
    """Both ALOHA followers as one LeRobot robot, both leaders as one teleoperator."""

    @full_matrix
    def test_aloha_bimanual_lerobot_teleoperate(self, aloha: RigRun, tmp_path: Path) -> None:
        loops, text = _teleoperate(_plugin_flags(ALOHA, aloha.endpoint, *ALOHA_ARMS), tmp_path)
        assert len(loops) >= 20, text[-3000:]
        # draccus parsed the arm lists into the plugin's configs.
        assert "'arms': ['left_follower', 'right_follower']" in text
        assert "'arms': ['left_leader', 'right_leader']" in text

    @full_matrix
    def test_aloha_bimanual_lerobot_record_and_igbt_reads_it(self, aloha: RigRun, tmp_path: Path) -> None:
        root = tmp_path / "aloha_ds"
        with Swing(aloha, "right_leader", 0, 8.0, 1.5):
            info = _record(_plugin_flags(ALOHA, aloha.endpoint, *ALOHA_ARMS), root, tmp_path)
        joints = ["waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate", "gripper"]
        names = [f"{side}_{j}" for side in ("left", "right") for j in joints]
        assert info["features"]["action"]["names"] == [f"{n}.pos" for n in names]
        assert info["features"]["observation.state"]["names"] == [
            f"{n}.{q}" for n in names for q in ("pos", "vel", "cur", "gate")
        ]
        assert info["total_frames"] > 20
        out = _igbt("dataset", "info", str(root)).stdout
        assert "left_waist.pos" in out and "right_gripper.gate" in out
        summary = _igbt("replay", "--dataset", str(root), "--config", str(ALOHA), "--no-ui")
        assert "rig aloha" in summary.stdout + summary.stderr

        sys.path.insert(0, str(ROOT))
        from agents.config import load_rig
        from server.recording.reader import open_dataset
        from server.recording.replay_model import EpisodeModel

        model = EpisodeModel(open_dataset(root), 0, load_rig(ALOHA))
        assert [(p.pair, p.follower) for p in model.layout.pairs] == [
            ("left", "left_follower"),
            ("right", "right_follower"),
        ]
        # The right leader's swing, in the right follower's goals and nowhere on the left.
        right, left = model.follower_path("right_follower")[:, 0], model.follower_path("left_follower")[:, 0]
        assert np.ptp(right) > 0.2 and np.ptp(left) < 0.05, (np.ptp(right), np.ptp(left))
