"""Record -> train -> roll out with LeRobot 0.4.4 itself on the emulated Koch (issue 19 part 4b).

1. `lerobot-record` through the plugin (igbt_follower + igbt_leader, teleop under IGBT) records
   two short episodes with one camera (a named pipe fed with frames: tests/support/camera_feed.py).
2. `lerobot-train` trains LeRobot's ACT on that dataset for 20 steps on the CPU, offline: no
   pretrained backbone (`pretrained_backbone_weights=null`), small dimensions, no VAE.
3. `lerobot-record --policy.path=<the checkpoint>` rolls the trained policy out on igbt_follower
   with `drive=policy`: its actions drive the follower through the coordinator's policy source and
   the agents' safety, and the follower's goals are the policy's actions.

Real processes, real Zenoh on loopback, the emulated buses as processes; LeRobot in .venv-lerobot.
"""

from __future__ import annotations

import json
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from camera_feed import CameraFeed
from rig_runner import RigRun, free_tcp_port
from test_lerobot_plugin import LEROBOT_BIN, LEROBOT_PY, _run

from agents import messages as wire

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "koch.toml"
W, H, FPS = 64, 48, 30

pytestmark = [
    pytest.mark.slow,
    pytest.mark.system,
    pytest.mark.skipif(not LEROBOT_PY.exists(), reason=f"{LEROBOT_PY} is missing: `make lerobot-venv`"),
]


def _robot(rig: RigRun, tmp: Path, camera: Path, *extra: str) -> list[str]:
    return [
        "--robot.type=igbt_follower",
        f"--robot.rig_config={CONFIG}",
        f"--robot.endpoint={rig.endpoint}",
        f"--robot.calibration_dir={tmp / 'cal'}",
        "--robot.connect_timeout_s=90",
        f"--robot.cameras={{front: {{type: opencv, index_or_path: {camera}, width: {W}, height: {H}, fps: {FPS}}}}}",
        *extra,
    ]


def _dataset(root: Path, repo: str, episodes: int, seconds: float) -> list[str]:
    return [
        f"--dataset.repo_id=local/{repo}",
        f"--dataset.root={root}",
        "--dataset.single_task=hold the pose",
        f"--dataset.fps={FPS}",
        f"--dataset.num_episodes={episodes}",
        f"--dataset.episode_time_s={seconds}",
        "--dataset.reset_time_s=0",
        "--dataset.push_to_hub=false",
        "--play_sounds=false",
        "--display_data=false",
    ]


class PolicyWatch:
    """The follower's states, the coordinator's statuses and the policy's actions, as they arrive."""

    def __init__(self, rig: RigRun) -> None:
        s, name = rig.observer.session, rig.rig.name
        self.lock = threading.Lock()
        self.states: list[tuple[float, wire.ArmState]] = []
        self.pairs: list[wire.PairStatus] = []
        self.actions: list[tuple[float, list[float]]] = []
        dec_state = wire.WireDecoder(wire.ArmState)
        dec_status = wire.WireDecoder(wire.CoordinatorStatus)
        dec_action = wire.WireDecoder(wire.PolicyAction)

        def on_state(sample) -> None:
            if (m := dec_state.try_decode(sample.payload.to_bytes())) is not None:
                with self.lock:
                    self.states.append((time.monotonic(), m))

        def on_status(sample) -> None:
            if (m := dec_status.try_decode(sample.payload.to_bytes())) is not None:
                with self.lock:
                    self.pairs.append(m.pairs[0])

        def on_action(sample) -> None:
            if (m := dec_action.try_decode(sample.payload.to_bytes())) is not None:
                with self.lock:
                    self.actions.append((time.monotonic(), list(m.goal_position_rad)))

        self._subs = [
            s.declare_subscriber(wire.key(name, "follower", "state"), on_state),
            s.declare_subscriber(wire.key(name, "coordinator", "status"), on_status),
            s.declare_subscriber(wire.key(name, "follower", "policy"), on_action),
        ]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


@pytest.fixture(scope="module")
def rig():
    with RigRun(CONFIG, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True, engage_timeout_s=90) as run:
        yield run


def test_a_policy_trained_on_a_recorded_dataset_drives_the_follower(rig: RigRun, tmp_path: Path) -> None:
    # 1. Demonstrations, recorded through the plugin under teleop.
    feed = CameraFeed(tmp_path / "cam-record", W, H, FPS).start()
    try:
        ds = tmp_path / "demos"
        cmd = [str(LEROBOT_BIN / "lerobot-record"), *_robot(rig, tmp_path, feed.path)]
        cmd += ["--teleop.type=igbt_leader", f"--teleop.rig_config={CONFIG}", f"--teleop.endpoint={rig.endpoint}"]
        cmd += [f"--teleop.calibration_dir={tmp_path / 'cal'}", "--teleop.connect_timeout_s=90"]
        _run(cmd + _dataset(ds, "igbt_demos", 2, 3), tmp_path)
    finally:
        feed.stop()
    info = json.loads((ds / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2 and info["features"]["observation.images.front"]["shape"] == [H, W, 3]

    # 2. ACT, trained on the CPU for 20 steps, offline.
    out = tmp_path / "train"
    train = [str(LEROBOT_BIN / "lerobot-train"), "--dataset.repo_id=local/igbt_demos", f"--dataset.root={ds}"]
    train += ["--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false"]
    train += ["--policy.pretrained_backbone_weights=null", "--policy.dim_model=64", "--policy.n_heads=2"]
    train += ["--policy.dim_feedforward=128", "--policy.n_encoder_layers=1", "--policy.n_decoder_layers=1"]
    train += ["--policy.chunk_size=10", "--policy.n_action_steps=10", "--policy.use_vae=false"]
    train += ["--batch_size=4", "--steps=20", "--save_freq=20", "--log_freq=5", "--eval_freq=0", "--num_workers=0"]
    train += ["--wandb.enable=false", f"--output_dir={out}", "--job_name=igbt_act"]
    log = _run(train, tmp_path)
    losses = [float(x) for x in re.findall(r"step:\d+ .*?loss:([0-9.]+)", log.stdout + log.stderr)]
    checkpoint = out / "checkpoints" / "000020" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file() and len(losses) == 4, (losses, log.stderr[-2000:])
    print(
        f"\n[figures] ACT on {info['total_frames']} frames, 20 steps on the CPU: "
        f"loss {losses[0]:.3f} -> {losses[-1]:.3f}"
    )

    # 3. The trained policy rolled out through the plugin, the coordinator's policy source and the agents.
    watch = PolicyWatch(rig)
    feed = CameraFeed(tmp_path / "cam-eval", W, H, FPS).start()
    try:
        ev = tmp_path / "eval"
        cmd = [str(LEROBOT_BIN / "lerobot-record"), *_robot(rig, tmp_path, feed.path, "--robot.drive=policy")]
        cmd += [f"--robot.policy_rate_hz={FPS}", f"--policy.path={checkpoint}"]
        _run(cmd + _dataset(ev, "eval_igbt_act", 1, 5), tmp_path)
        time.sleep(1.0)
    finally:
        feed.stop()
        watch.close()
    assert json.loads((ev / "meta" / "info.json").read_text())["total_frames"] > 30  # 81 in 5 s under two hogs
    with watch.lock:
        pairs, actions, states = list(watch.pairs), list(watch.actions), list(watch.states)
    assert any(p.source == "policy" and p.policy.startswith("tracking") for p in pairs), {p.policy for p in pairs}
    assert pairs[-1].source == "teleop"  # disconnect() handed back
    assert len(actions) > 30
    # While the policy source tracked, the follower's goals were the policy's actions (interpolated).
    t_a = np.array([t for t, _ in actions])
    a = np.array([q for _, q in actions])
    during = [(t, m) for t, m in states if t_a[0] + 1.0 <= t <= t_a[-1] and not m.holding]
    assert len(during) > 100
    goals = np.array([m.goal_position_rad for _, m in during])
    want = np.array([[np.interp(t, t_a, a[:, k]) for k in range(a.shape[1])] for t, _ in during])
    err = np.median(np.abs(goals - want), axis=0)
    print(
        f"[figures] rollout: {len(actions)} actions at {FPS} Hz; follower goal vs policy action, "
        f"median per joint {np.round(err, 4).tolist()} rad"
    )
    assert np.all(err < 0.05), err
