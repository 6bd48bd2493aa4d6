"""LeRobot 0.4.4 itself loads the datasets our writer makes (also after a SIGKILL'd recording).

LeRobot lives in the separate .venv-lerobot (`make test` builds it with
scripts/install_lerobot_venv.sh); tests/support/lerobot_load_check.py runs there with HF_HUB_OFFLINE=1
and prints what `LeRobotDataset("local/test", root=ROOT)` saw as JSON.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
import recording_synth as synth

from server.recording.dataset import DatasetWriter, open_dataset

pytestmark = pytest.mark.slow  # real processes or long simulations: not in make test-fast

REPO = Path(__file__).resolve().parents[1]
LEROBOT_PY = REPO / ".venv-lerobot" / "bin" / "python"


def lerobot_load(root: Path, *indices: int) -> dict:
    if not LEROBOT_PY.exists():
        pytest.fail(
            f"{LEROBOT_PY} is missing: `make test` builds .venv-lerobot (or run `make lerobot-venv`, about 2 minutes)"
        )
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(root.parent / "hf-home")}
    proc = subprocess.run(
        [str(LEROBOT_PY), str(REPO / "tests" / "support" / "lerobot_load_check.py"), str(root), *map(str, indices)],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        cwd=REPO,
        check=False,
    )
    assert proc.returncode == 0, f"LeRobot failed to load {root}:\n{proc.stderr[-4000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    root = tmp_path_factory.mktemp("lerobot") / "ds"
    with DatasetWriter.create(
        root, repo_id="local/test", fps=synth.FPS, features=synth.features(True), robot_type="koch"
    ) as w:
        for e in range(2):  # 2 s each at 50 fps
            synth.record(w, e, 100, True, task=f"task {e}")
    return root, lerobot_load(root)


def test_lerobot_counts_and_features(written: tuple[Path, dict]) -> None:
    _, out = written
    assert (out["num_episodes"], out["num_frames"], out["len"], out["fps"]) == (2, 200, 200, 50)
    assert out["features"]["observation.state"] == {"dtype": "float32", "shape": [6], "names": synth.JOINTS}
    assert out["features"][synth.CAM]["shape"] == [48, 64, 3]
    assert out["video_keys"] == [synth.CAM]
    assert [(e["from"], e["to"]) for e in out["episodes"]] == [(0, 100), (100, 200)]
    assert {"observation.state", synth.CAM, "timestamp"} <= set(out["stats_keys"])


def test_lerobot_items_equal_written(written: tuple[Path, dict]) -> None:
    _, out = written
    np.testing.assert_allclose(out["timestamps"], [i / 50 for e in range(2) for i in range(100)], atol=1e-6)
    for idx, item in out["items"].items():
        ep, i = divmod(int(idx), 100)
        assert (item["episode_index"], item["frame_index"], item["task"]) == (ep, i, f"task {ep}")
        assert item["shapes"][synth.CAM] == [3, 48, 64] and item["shapes"]["action"] == [6]
        np.testing.assert_allclose(item["numeric"]["action"], synth.numeric(ep, i)["action"], rtol=1e-6)
        np.testing.assert_allclose(item["numeric"]["observation.gate"], synth.numeric(ep, i)["observation.gate"][0])
        written_means = synth.image(ep, i).reshape(-1, 3).mean(axis=0) / 255.0
        np.testing.assert_allclose(item["video_channel_mean"][synth.CAM], written_means, atol=0.03)


def test_lerobot_loads_after_sigkill(tmp_path: Path) -> None:
    root = tmp_path / "killed"
    synth.kill_mid_episode(root, video=True, after_s=0.6)
    out = lerobot_load(root)  # before any repair: the partial episode is invisible
    assert (out["num_episodes"], out["num_frames"]) == (2, 200)
    with DatasetWriter.open(root, fps=synth.FPS, features=synth.features(True)) as w:
        assert w.recovered.startswith("recovered"), w.recovered
        synth.record(w, 3, 20)
    ours = open_dataset(root)
    recovered = ours.episodes[2]["length"]
    out = lerobot_load(root, 200 + recovered - 1)
    assert (out["num_episodes"], out["num_frames"]) == (4, 200 + recovered + 20) == (4, ours.num_frames)
    last_of_recovered = out["items"][str(200 + recovered - 1)]
    assert (last_of_recovered["episode_index"], last_of_recovered["task"]) == (2, "interrupted")
    assert last_of_recovered["shapes"][synth.CAM] == [3, 48, 64]


def test_lerobot_loads_recovered_numeric_only(tmp_path: Path) -> None:
    root = tmp_path / "numeric"
    synth.kill_mid_episode(root, video=False)
    with DatasetWriter.open(root, fps=synth.FPS, features=synth.features(False)) as w:
        assert w.recovered.startswith("recovered")
    ours = open_dataset(root)
    out = lerobot_load(root)
    assert out["num_episodes"] == 3 and out["video_keys"] == []
    assert out["num_frames"] == ours.num_frames == 200 + ours.episodes[2]["length"]
    last = out["items"][str(out["num_frames"] - 1)]
    assert (last["episode_index"], last["task"]) == (2, "interrupted")
    np.testing.assert_allclose(
        last["numeric"]["observation.state"], synth.numeric(2, last["frame_index"])["observation.state"], rtol=1e-6
    )


def test_lerobot_loads_an_episode_the_recorder_flagged_for_its_stale_frames(tmp_path: Path) -> None:
    """The quality counts (issue 18 part 5) ride in the igbt/metadata JSON column: no new columns."""
    from server.recording.quality import EpisodeQuality

    root = tmp_path / "ds"
    quality = EpisodeQuality(frames=60, stale=40, late=2).metadata()
    with DatasetWriter.create(
        root, repo_id="local/test", fps=synth.FPS, features=synth.features(False), robot_type="koch"
    ) as w:
        synth.record(w, 0, 50, False)
        w.begin_episode(task="push the block", metadata={"mode": "igbt"})
        for i in range(60):
            w.add_frame(synth.frame(1, i, False), timestamp_s=i / synth.FPS)
        w.end_episode(
            success=False, notes="[40 frames sampled while an arm's state was stale]", metadata={"quality": quality}
        )
    out = lerobot_load(root)
    assert (out["num_episodes"], out["num_frames"]) == (2, 110)
    ep = open_dataset(root).episodes[1]
    assert ep["success"] is False and ep["metadata"]["quality"] == quality and ep["metadata"]["mode"] == "igbt"
    assert "quality" not in open_dataset(root).episodes[0]["metadata"]
