"""Synthetic recorded episodes for the replay tests (tests/test_recording_replay*.py): a sine on
the xm430_pair's joint in the rig's feature layout, with an optional camera."""

from __future__ import annotations

from pathlib import Path
from typing import overload

import numpy as np

from agents.config import load_rig
from server.recording.dataset import DatasetWriter
from server.recording.features import rig_layout

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "configs" / "xm430_pair.toml"
FPS = 50
CAM_HW = (240, 320)
SINE_AMP_RAD, SINE_HZ = 0.35, 0.4


@overload
def sine_q(t: float) -> float: ...
@overload
def sine_q(t: np.ndarray) -> np.ndarray: ...
def sine_q(t: np.ndarray | float) -> np.ndarray | float:
    """Within the follower's limits and short of its obstacle (0.8 rad)."""
    return SINE_AMP_RAD * np.sin(2 * np.pi * SINE_HZ * np.asarray(t))


def camera_image(i: int) -> np.ndarray:
    h, w = CAM_HW
    img = np.zeros((h, w, 3), dtype=np.uint8)
    img[..., 1] = 60
    c = (4 * i) % (w - 40)
    img[80:160, c : c + 40] = (250, 40, 40)
    return img


def frame(layout, i: int, camera: bool) -> dict[str, np.ndarray]:
    """Frame ``i``: the follower follows the sine ``action`` 20 ms late; the leader leads by 20 ms."""
    t = i / FPS
    f = {k: np.zeros(v.shape, dtype=np.float32) for k, v in layout.features.items() if not v.is_video}
    f["action"][0] = sine_q(t)
    f["observation.state"][0] = sine_q(t - 0.02)
    f["observation.leader.state"][0] = sine_q(t + 0.02)
    f["observation.effort"][0] = 0.2 * np.cos(2 * np.pi * SINE_HZ * t)
    f["observation.leader.effort"][0] = -0.1 * np.cos(2 * np.pi * SINE_HZ * t)
    f["observation.gate"][0] = 0.05 + 0.01 * i
    f["observation.feedforward"][0] = 0.01
    f["observation.mode"][0] = 2
    if camera:
        f["observation.images.scene"] = camera_image(i)
    return f


def write_dataset(root: Path, seconds: float, camera: bool, config: Path = CONFIG) -> Path:
    rig = load_rig(config)
    layout = rig_layout(rig, camera_shapes={"scene": CAM_HW} if camera else {})
    with DatasetWriter.create(
        root,
        repo_id="local/replay",
        fps=FPS,
        features=layout.features,
        robot_type=rig.name,
        metadata={"rig": rig.name, "config": str(config)},
    ) as w:
        w.begin_episode(task="follow the sine", metadata={"mode": "igbt"})
        for i in range(int(seconds * FPS)):
            w.add_frame(frame(layout, i, camera), timestamp_s=i / FPS)
        w.end_episode(success=True, notes="synthetic")
    return root
