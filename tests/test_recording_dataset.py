"""The LeRobotDataset v3.0 writer and reader: round trip, append, refusals, crash recovery, disk errors."""

from __future__ import annotations

import errno
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import recording_synth as synth

from server.recording import dataset_cli
from server.recording import lerobot_meta as lm
from server.recording.dataset import DatasetError, DatasetWriter, Feature, open_dataset


def make(root: Path, episodes: int = 2, n: int = 100, video: bool = True) -> None:
    with DatasetWriter.create(
        root,
        repo_id="local/test",
        fps=synth.FPS,
        features=synth.features(video),
        robot_type="koch",
        metadata={"rig": "koch"},
    ) as w:
        for e in range(episodes):
            assert synth.record(w, e, n + 10 * e, video, task="push" if e % 2 == 0 else "pull", success=e == 0) == e


@pytest.fixture(scope="module")
def two(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ds") / "two"
    make(root)
    return root


def test_round_trip_frames_timestamps_names(two: Path) -> None:
    ds = open_dataset(two)
    assert (ds.num_episodes, ds.num_frames, ds.fps, ds.robot_type) == (2, 210, 50, "koch")
    assert ds.tasks == ["push", "pull"]
    assert ds.features["observation.state"].names == synth.JOINTS
    assert ds.features[synth.CAM].shape == (48, 64, 3)
    assert ds.info["codebase_version"] == "v3.0"
    fr = ds.frames(1)
    assert fr["observation.state"].shape == (110, 6) and fr["observation.state"].dtype == np.float32
    assert fr["observation.gate"].shape == (110,)
    expect = np.stack([synth.numeric(1, i)["observation.effort"] for i in range(110)])
    np.testing.assert_array_equal(fr["observation.effort"], expect)
    np.testing.assert_array_equal(fr["frame_index"], np.arange(110))
    np.testing.assert_array_equal(fr["index"], np.arange(100, 210))
    np.testing.assert_allclose(fr["timestamp"], np.arange(110) / 50, atol=1e-6)
    assert set(fr["episode_index"]) == {1} and set(fr["task_index"]) == {1}


def test_episode_metadata(two: Path) -> None:
    ds = open_dataset(two)
    e0, e1 = ds.episodes
    assert (e0["success"], e1["success"]) == (True, False)
    assert e1["notes"] == "episode 1" and e1["metadata"] == {"mode": "igbt", "rate_hz": 250}
    assert (e1["dataset_from_index"], e1["dataset_to_index"], e1["length"]) == (100, 210, 110)
    assert e1[f"videos/{synth.CAM}/to_timestamp"] == pytest.approx(110 / 50)
    assert ds.metadata == {"rig": "koch"} and e1["recovered"] is False


def test_stats_match_numpy(two: Path) -> None:
    ds = open_dataset(two)
    allq = np.concatenate([ds.frames(e)["observation.state"] for e in range(2)]).astype(np.float64)
    s = ds.stats["observation.state"]
    np.testing.assert_allclose(s["mean"], allq.mean(0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(s["std"], allq.std(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(s["min"], allq.min(0))
    assert int(s["count"][0]) == 210
    assert set(s) >= {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    img = ds.stats[synth.CAM]
    assert np.asarray(img["mean"]).shape == (3, 1, 1)
    assert float(np.min(img["min"])) >= 0.0 and float(np.max(img["max"])) <= 1.0
    assert set(ds.stats) >= {"timestamp", "frame_index", "episode_index", "index", "task_index"}


def test_video_frames_close_to_written(two: Path) -> None:
    ds = open_dataset(two)
    frames = list(ds.video_frames(1, synth.CAM))
    assert len(frames) == 110
    np.testing.assert_allclose([t for t, _ in frames], np.arange(110) / 50, atol=1e-6)
    for i in (0, 55, 109):
        err = np.abs(frames[i][1].astype(int) - synth.image(1, i).astype(int)).mean()
        assert err < 8, f"frame {i} differs by {err:.1f}/255 on average"
    assert ds.info["features"][synth.CAM]["info"]["video.codec"] in ("av1", "h264", "mpeg4")


def test_append_continues_indices_and_reuses_tasks(tmp_path: Path) -> None:
    make(tmp_path / "a", episodes=1, n=20)
    with DatasetWriter.open(tmp_path / "a", fps=50, features=synth.features()) as w:
        assert w.recovered == ""
        assert synth.record(w, 1, 15, task="push") == 1
    ds = open_dataset(tmp_path / "a")
    assert ds.num_frames == 35 and ds.tasks == ["push"]
    np.testing.assert_array_equal(ds.frames(1)["index"], np.arange(20, 35))


@pytest.mark.parametrize(
    "change, needle",
    [
        (lambda f: f.pop("observation.effort"), "observation.effort: in the dataset"),
        (lambda f: f.__setitem__("action", Feature("float32", (7,), None)), "action: shape (6,)"),
        (lambda f: f.__setitem__("action", Feature("float32", (6,), list("abcdef"))), "action: names"),
        (lambda f: f.__setitem__(synth.CAM, Feature("video", (96, 128, 3), None)), "observation.images.scene: shape"),
    ],
)
def test_append_refuses_feature_mismatch(two: Path, change, needle: str) -> None:
    feats = synth.features()
    change(feats)
    with pytest.raises(DatasetError, match="cannot append") as exc:
        DatasetWriter.open(two, fps=50, features=feats)
    assert needle in str(exc.value)


def test_append_refuses_other_fps(two: Path) -> None:
    with pytest.raises(DatasetError, match="fps: dataset has 50, recorder asks 30"):
        DatasetWriter.open(two, fps=30, features=synth.features())


def test_create_refuses_nonempty_and_open_refuses_non_dataset(two: Path, tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not empty"):
        DatasetWriter.create(two, repo_id="x/y", fps=50, features=synth.features())
    with pytest.raises(DatasetError, match="not a dataset"):
        DatasetWriter.open(tmp_path, fps=50, features=synth.features())


def test_frame_refusals(tmp_path: Path) -> None:
    with DatasetWriter.create(tmp_path / "r", repo_id="x/y", fps=50, features=synth.features(False)) as w:
        w.begin_episode(task="t")
        w.add_frame(synth.frame(0, 0, False), timestamp_s=0.0)
        with pytest.raises(DatasetError, match="off the 50 Hz grid"):
            w.add_frame(synth.frame(0, 1, False), timestamp_s=0.0215)
        w.add_frame(synth.frame(0, 1, False), timestamp_s=0.02 + 5e-5)  # inside the 1e-4 s tolerance
        bad = synth.frame(0, 2, False)
        bad["action"] = np.zeros(5)
        with pytest.raises(DatasetError, match="action has shape"):
            w.add_frame(bad, timestamp_s=0.04)
        with pytest.raises(DatasetError, match="missing"):
            w.add_frame({"action": np.zeros(6)}, timestamp_s=0.04)
        assert w.end_episode() == 0
    assert open_dataset(tmp_path / "r").num_frames == 2


def test_discard_leaves_nothing(tmp_path: Path) -> None:
    make(tmp_path / "d", episodes=1, n=10)
    with DatasetWriter.open(tmp_path / "d", fps=50, features=synth.features()) as w:
        w.begin_episode(task="to drop")
        for i in range(5):
            w.add_frame(synth.frame(9, i), timestamp_s=i / 50)
        w.discard_episode()
    ds = open_dataset(tmp_path / "d")
    assert ds.num_episodes == 1 and ds.tasks == ["push"]
    assert not (tmp_path / "d" / lm.PARTIAL_DIR).exists()
    assert len(list((tmp_path / "d" / "data").rglob("*.parquet"))) == 1


def test_second_writer_refused(two: Path) -> None:
    with (
        DatasetWriter.open(two, fps=50, features=synth.features()),
        pytest.raises(DatasetError, match="another process is writing"),
    ):
        DatasetWriter.open(two, fps=50, features=synth.features())


@pytest.mark.slow
def test_sigkill_with_video_recovers_the_frames_data_and_video_share(tmp_path: Path) -> None:
    root = tmp_path / "k"
    synth.kill_mid_episode(root, video=True, after_s=0.6)
    assert (root / lm.PARTIAL_DIR).exists()
    assert open_dataset(root).num_episodes == 2  # loadable before any repair
    with DatasetWriter.open(root, fps=50, features=synth.features()) as w:
        assert w.recovered.startswith("recovered the interrupted episode 2 ("), w.recovered
        assert synth.record(w, 3, 10) == 3
    ds = open_dataset(root)
    assert ds.num_episodes == 4 and not (root / lm.PARTIAL_DIR).exists()
    ep = ds.episodes[2]
    assert ep["recovered"] is True and ep["success"] is False and ep["length"] >= 20
    video = list(ds.video_frames(2, synth.CAM))
    assert len(video) == ep["length"] == len(ds.frames(2)["timestamp"])
    for i in (0, ep["length"] - 1):  # the right frames, in order (h264 is lossy: compare levels)
        t, img = video[i]
        assert t == pytest.approx(i / 50, abs=1e-6)
        assert abs(float(img[..., 1].mean()) - float(synth.image(2, i)[..., 1].mean())) < 4.0
    expect = np.stack([synth.numeric(2, i)["observation.state"] for i in range(ep["length"])])
    np.testing.assert_array_equal(ds.frames(2)["observation.state"], expect)
    assert len(list(ds.video_frames(3, synth.CAM))) == 10


def test_a_staged_video_without_a_readable_frame_is_discarded(tmp_path: Path) -> None:
    root = tmp_path / "v"
    synth.kill_mid_episode(root, video=True)
    (root / lm.PARTIAL_DIR / f"{synth.CAM}.mp4").write_bytes(b"\x00" * 64)  # a torn first fragment
    with DatasetWriter.open(root, fps=50, features=synth.features()) as w:
        assert w.recovered.startswith("discarded an interrupted episode ("), w.recovered
        assert "its video has no readable frame" in w.recovered
    assert open_dataset(root).num_episodes == 2 and not (root / lm.PARTIAL_DIR).exists()


def test_sigkill_numeric_only_recovers_partial(tmp_path: Path) -> None:
    root = tmp_path / "n"
    synth.kill_mid_episode(root, video=False)
    with DatasetWriter.open(root, fps=50, features=synth.features(False)) as w:
        assert w.recovered.startswith("recovered the interrupted episode 2 (")
    ds = open_dataset(root)
    ep = ds.episodes[2]
    assert ep["recovered"] is True and ep["success"] is False and ep["length"] >= 30
    fr = ds.frames(2)
    expect = np.stack([synth.numeric(2, i)["observation.state"] for i in range(ep["length"])])
    np.testing.assert_array_equal(fr["observation.state"], expect)
    assert ds.tasks == ["push the block", "interrupted"]


def test_orphans_beyond_totals_removed(tmp_path: Path) -> None:
    root = tmp_path / "o"
    make(root, episodes=1, n=10)
    orphan = root / "data/chunk-000/file-001.parquet"
    orphan.write_bytes((root / "data/chunk-000/file-000.parquet").read_bytes())
    tmp = root / "meta" / (lm.TMP_PREFIX + "info.json.123")
    tmp.write_text("{}")
    with DatasetWriter.open(root, fps=50, features=synth.features()) as w:
        assert "removed 2 file(s)" in w.recovered
    assert not orphan.exists() and not tmp.exists()


def test_unwritable_path_refused(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(DatasetError, match="cannot write the dataset"):
        DatasetWriter.create(blocker / "ds", repo_id="x/y", fps=50, features=synth.features())
    with pytest.raises(DatasetError, match="cannot write the dataset"):
        DatasetWriter.create("/proc/igbt-dataset", repo_id="x/y", fps=50, features=synth.features())


def test_low_disk_refused_up_front(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="MB free on the disk"):
        DatasetWriter.create(
            tmp_path / "big", repo_id="x/y", fps=50, features=synth.features(), expected_episode_s=1e12
        )
    DatasetWriter.create(tmp_path / "big", repo_id="x/y", fps=50, features=synth.features()).close()


def test_enospc_during_commit_keeps_committed(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "full"
    make(root, episodes=1, n=10)
    before = (root / lm.INFO_PATH).read_text()
    w = DatasetWriter.open(root, fps=50, features=synth.features())
    w.begin_episode(task="new task")
    for i in range(10):
        w.add_frame(synth.frame(1, i), timestamp_s=i / 50)

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(lm.pq, "write_table", full)
    with pytest.raises(DatasetError, match="disk full while writing episode 1"):
        w.end_episode()
    monkeypatch.undo()
    assert not w.in_episode
    assert (root / lm.INFO_PATH).read_text() == before
    assert not list(root.rglob(lm.TMP_PREFIX + "*"))
    assert not (root / "videos" / synth.CAM / "chunk-000" / "file-001.mp4").exists()
    assert synth.record(w, 1, 5) == 1  # space is back: recording goes on
    w.close()
    assert open_dataset(root).num_frames == 15


def test_enospc_while_staging_stops_episode(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "full2"
    w = DatasetWriter.create(root, repo_id="x/y", fps=50, features=synth.features(False))
    w.begin_episode(task="t")
    w.add_frame(synth.frame(0, 0, False), timestamp_s=0.0)
    monkeypatch.setattr(
        "server.recording.staging.os.write",
        lambda *a: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left on device")),
    )
    with pytest.raises(DatasetError, match="disk full while staging frame 1"):
        w.add_frame(synth.frame(0, 1, False), timestamp_s=0.02)
    assert not w.in_episode and not (root / lm.PARTIAL_DIR).exists()
    w.close()


def test_cli_info(two: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from server.cli import main

    assert main(["dataset", "info", str(two)]) == 0
    out = capsys.readouterr().out
    for text in (
        "episodes    2",
        "frames      210",
        "observation.state",
        "shoulder_pan",
        "push",
        "codec",
        "(48, 64, 3)",
    ):
        assert text in out
    assert main(["dataset", "info", str(two), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert [e["success"] for e in s["per_episode"]] == [True, False]
    assert s["duration_s"] == pytest.approx(4.2)
    with pytest.raises(SystemExit) as exited:  # a usage error, at parse time: one line, exit code 2
        main(["dataset", "info", str(two.parent / "none")])
    assert exited.value.code == 2 and "no such folder" in capsys.readouterr().err
    assert dataset_cli.SUBCOMMANDS.keys() >= {"info"}


def test_lerobot_would_glob_only_committed(two: Path) -> None:
    """LeRobot loads every data/*/*.parquet: temporary names must never match that pattern."""
    assert lm.tmp_path_for(two / "data/chunk-000/file-000.parquet").suffix != ".parquet"
    assert sum(pq.read_metadata(p).num_rows for p in (two / "data").glob("*/*.parquet")) == 210


def test_real_disk_full_on_tiny_tmpfs(tmp_path: Path) -> None:
    """A real ENOSPC: a 70 MB tmpfs, filled up after the up-front check passed."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if (
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=70m", "tmpfs", str(mnt)], capture_output=True, check=False
        ).returncode
        != 0
    ):
        pytest.skip("cannot mount a tmpfs here (needs root); the injected-ENOSPC tests still run")
    try:
        root = mnt / "ds"
        w = DatasetWriter.create(root, repo_id="x/y", fps=50, features=synth.features(False), expected_episode_s=10)
        try:
            synth.record(w, 0, 50, video=False)

            def fill() -> None:  # leave ~64 kB
                st = os.statvfs(mnt)
                with open(mnt / "filler", "wb") as f:
                    f.write(b"\0" * (st.f_bavail * st.f_frsize - 64 * 1024))

            fill()
            with pytest.raises(DatasetError, match="MB free on the disk"):
                w.begin_episode(task="t")  # refused up front
            (mnt / "filler").unlink()
            w.begin_episode(task="t")
            fill()
            with pytest.raises(DatasetError, match="disk full"):
                for i in range(100_000):
                    w.add_frame(synth.frame(1, i, False), timestamp_s=i / 50)
            assert not w.in_episode
        finally:
            w.close()
        ds = open_dataset(root)
        assert (ds.num_episodes, ds.num_frames) == (1, 50)
        (mnt / "filler").unlink()
        with DatasetWriter.open(root, fps=50, features=synth.features(False), expected_episode_s=10) as w2:
            assert synth.record(w2, 1, 10, video=False) == 1
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
