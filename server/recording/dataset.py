"""Write and read LeRobotDataset v3.0 datasets on local disk (Parquet via pyarrow, MP4 via PyAV).

    w = DatasetWriter.create(root, repo_id="local/x", fps=50, features=..., robot_type="koch")
    w = DatasetWriter.open(root, fps=50, features=...)        # append; refuses a mismatch
    w.begin_episode(task="push the block", metadata={"mode": "igbt"})
    w.add_frame({...}, timestamp_s=t)                          # t on the 1/fps grid
    w.end_episode(success=True, notes="")                      # durable when it returns
    ds = open_dataset(root)

Episodes are durable at ``end_episode``; the episode in progress lives in ``ROOT/.partial/``.
On ``open`` a crashed episode is recovered (the frames its CRC-checked records and every video
have become an episode marked ``success=False, recovered=True``; server/recording/recover.py) or
discarded (nothing usable), and files beyond the committed totals are removed; ``w.recovered``
says what happened. Committed videos are plain MP4s whose header counts the frames.
"""

from __future__ import annotations

import datetime as _dt
import fcntl
import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from server.recording import checks, staging
from server.recording import episode_files as ef
from server.recording import lerobot_meta as lm
from server.recording import stats as st
from server.recording.lerobot_meta import DatasetError, Feature
from server.recording.reader import Dataset, open_dataset
from server.recording.recover import recover_videos
from server.recording.video import VideoEncoder, copy_video, pick_codec, video_info

__all__ = ["Dataset", "DatasetError", "DatasetWriter", "Feature", "open_dataset"]

TIMESTAMP_TOLERANCE_S = 1e-4
CODEC_OF = {"av1": "libsvtav1", "h264": "libx264", "mpeg4": "mpeg4"}  # info.json codec -> encoder
DEFAULT_EPISODE_S = 120.0


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


class DatasetWriter:
    """Appends episodes to one dataset; one writer per dataset at a time (a lock file says so).

    Not thread-safe: call it from one thread (the recorder's). Video encoding runs in a thread of
    its own per camera behind a bounded queue.
    """

    def __init__(
        self,
        root: Path,
        info: dict[str, Any],
        features: dict[str, Feature],
        *,
        codec: str | None,
        expected_episode_s: float,
    ) -> None:
        self.root = root
        self.info = info
        self.features = features
        self.fps = int(info["fps"])
        self.video_keys = [k for k, f in features.items() if f.is_video]
        if codec is None and self.video_keys:  # on append, keep the codec the dataset already uses
            used = info["features"][self.video_keys[0]].get("info", {}).get("video.codec")
            codec = CODEC_OF.get(used or "")
        # The config's names ("h264", "av1") are codecs, not encoders: pick the encoder whose
        # options (server.recording.video.codec_options) we set.
        self.codec = pick_codec(CODEC_OF.get(codec, codec) if codec else None) if self.video_keys else ""
        self.expected_episode_s = float(expected_episode_s)
        self.recovered = ""
        self._rows: list[dict[str, Any]] = []
        self._tasks: list[str] = []
        self._ep: dict[str, Any] | None = None
        self._closed = False
        self._lock_fd = os.open(root / ".igbt-lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._lock_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(self._lock_fd)
            raise DatasetError(
                f"another process is writing the dataset {root}: stop it (or record to another --dataset path)"
            ) from exc

    # ------------------------------------------------------------ create / open
    @classmethod
    def create(
        cls,
        root: str | Path,
        *,
        repo_id: str,
        fps: int,
        features: Mapping[str, Feature],
        robot_type: str | None = None,
        metadata: Mapping[str, Any] | None = None,
        codec: str | None = None,
        expected_episode_s: float = DEFAULT_EPISODE_S,
    ) -> DatasetWriter:
        root = Path(root)
        feats = {k: Feature(f.dtype, tuple(f.shape), list(f.names) if f.names else None) for k, f in features.items()}
        lm.validate_features(feats)
        metadata = checks.json_metadata(metadata, "dataset")
        if int(fps) != fps or fps <= 0:
            raise DatasetError(f"fps {fps} is not a positive whole number: LeRobot datasets need one")
        if root.exists() and any(root.iterdir()):
            raise DatasetError(
                f"{root} exists and is not empty: append with `--append`/DatasetWriter.open, "
                "or choose a new --dataset path"
            )
        checks.probe_writable(root)
        checks.check_space(root, feats, int(fps), expected_episode_s, "creating the dataset")
        info = {
            "codebase_version": lm.CODEBASE_VERSION,
            "robot_type": robot_type,
            "total_episodes": 0,
            "total_frames": 0,
            "total_tasks": 0,
            "chunks_size": lm.CHUNKS_SIZE,
            "data_files_size_in_mb": lm.DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": lm.VIDEO_FILES_SIZE_IN_MB,
            "fps": int(fps),
            "splits": {},
            "data_path": lm.DATA_PATH,
            "video_path": lm.VIDEO_PATH if any(f.is_video for f in feats.values()) else None,
            "features": {
                **{k: lm.feature_to_info(f, int(fps)) for k, f in feats.items()},
                **{k: {"dtype": dt, "shape": [1], "names": None} for k, dt in lm.INDEX_FEATURES.items()},
            },
        }
        w = cls(root, info, feats, codec=codec, expected_episode_s=expected_episode_s)
        with lm.disk_errors("creating the dataset", root):
            lm.write_json_atomic(
                root / lm.IGBT_PATH,
                {"repo_id": repo_id, "created_at": _now(), "writer": "igbt-teleop", "metadata": dict(metadata or {})},
            )
            lm.write_json_atomic(root / lm.INFO_PATH, info)
        return w

    @classmethod
    def open(
        cls,
        root: str | Path,
        *,
        fps: int,
        features: Mapping[str, Feature],
        codec: str | None = None,
        expected_episode_s: float = DEFAULT_EPISODE_S,
    ) -> DatasetWriter:
        root = Path(root)
        feats = {k: Feature(f.dtype, tuple(f.shape), list(f.names) if f.names else None) for k, f in features.items()}
        try:
            info = json.loads((root / lm.INFO_PATH).read_text())
        except FileNotFoundError as exc:
            raise DatasetError(
                f"{root} is not a dataset (no {lm.INFO_PATH}): create it instead (DatasetWriter.create / drop --append)"
            ) from exc
        except ValueError as exc:
            raise DatasetError(f"{root / lm.INFO_PATH} is not valid JSON ({exc}): restore it from a backup") from exc
        if info.get("codebase_version") != lm.CODEBASE_VERSION:
            raise DatasetError(
                f"{root} is LeRobot {info.get('codebase_version')}, not {lm.CODEBASE_VERSION}: "
                "convert it with LeRobot's converter, or record to a new path"
            )
        diffs = lm.feature_mismatches(lm.info_user_features(info), info["fps"], feats, fps)
        if diffs:
            raise DatasetError(
                f"cannot append to {root}: its features differ from the recorder's:\n  "
                + "\n  ".join(diffs)
                + "\nrecord to a new --dataset path, or change the rig/"
                "recording config back"
            )
        checks.probe_writable(root)
        checks.check_space(root, feats, int(fps), expected_episode_s, "opening the dataset")
        w = cls(root, info, feats, codec=codec, expected_episode_s=expected_episode_s)
        try:
            with lm.disk_errors("opening the dataset", root):
                w._load_committed()
                w._repair()
        except BaseException:
            w.close()
            raise
        return w

    @classmethod
    def open_or_create(
        cls,
        root: str | Path,
        *,
        repo_id: str,
        fps: int,
        features: Mapping[str, Feature],
        robot_type: str | None = None,
        metadata: Mapping[str, Any] | None = None,
        **kw: Any,
    ) -> DatasetWriter:
        """``open`` when ROOT holds a dataset, else ``create``."""
        if (Path(root) / lm.INFO_PATH).exists():
            return cls.open(root, fps=fps, features=features, **kw)
        return cls.create(
            root, repo_id=repo_id, fps=fps, features=features, robot_type=robot_type, metadata=metadata, **kw
        )

    def _load_committed(self) -> None:
        n = int(self.info["total_episodes"])
        path = self.root / lm.EPISODES_PATH
        rows = pq.read_table(path).to_pylist() if path.exists() else []
        self._rows = sorted((r for r in rows if r["episode_index"] < n), key=lambda r: r["episode_index"])
        if len(self._rows) != n:
            raise DatasetError(
                f"{path} has {len(self._rows)} of the {n} committed episodes: the dataset is "
                "damaged; restore meta/ from a backup"
            )
        tasks_path = self.root / lm.TASKS_PATH
        self._tasks = lm.read_tasks(tasks_path) if tasks_path.exists() else []

    def _repair(self) -> None:
        """Deal with a crashed episode, then remove every file beyond the committed totals."""
        n = len(self._rows)
        notes: list[str] = []
        header, ts, arrays = staging.load(self.root)
        partial = self.root / lm.PARTIAL_DIR
        if partial.exists():
            frames = len(ts)
            fits = (
                header is not None
                and frames > 0
                and header.get("episode_index") == n
                and [tuple(x) for x in header["layout"]] == staging.layout(self.features)
            )
            length = frames
            videos: dict[str, Path] = {}
            image_stats: dict[str, st.Stats] = {}
            if fits and self.video_keys:
                length, videos, image_stats = recover_videos(partial, self.video_keys, frames)
            if header is not None and fits and length > 0:
                self._cleanup_orphans(n)
                cut = f"; cut to the {length} frames every video has" if length < frames else ""
                idx = self._commit(
                    task=header["task"],
                    metadata=header.get("metadata", {}),
                    arrays={k: v[:length] for k, v in arrays.items()},
                    length=length,
                    image_stats=image_stats,
                    success=False,
                    notes="recovered after an interrupted recording",
                    recovered=True,
                    videos=videos,
                )
                notes.append(
                    f"recovered the interrupted episode {idx} ({length} frames, {length / self.fps:.2f} s"
                    f"{cut}) as success=False, recovered=True"
                )
            else:
                why = (
                    "its video has no readable frame"
                    if fits and self.video_keys
                    else "it had no readable frames"
                    if header is not None and frames == 0
                    else "it does not fit this dataset"
                )
                notes.append(f"discarded an interrupted episode ({frames} frames staged; {why})")
            shutil.rmtree(partial)
        removed = self._cleanup_orphans(len(self._rows))
        if removed:
            notes.append(f"removed {removed} file(s) beyond the committed episodes")
        self.recovered = "; ".join(notes)

    def _cleanup_orphans(self, n: int) -> int:
        removed = 0
        for sub in ("data", "videos", "meta"):
            base = self.root / sub
            if not base.exists():
                continue
            for p in base.rglob("*"):
                if not p.is_file():
                    continue
                stale = p.name.startswith(lm.TMP_PREFIX)
                if not stale and sub in ("data", "videos") and p.name.startswith("file-"):
                    chunk = int(p.parent.name.split("-")[1])
                    file = int(p.stem.split("-")[1])
                    stale = chunk * lm.CHUNKS_SIZE + file >= n
                if stale:
                    p.unlink()
                    removed += 1
        return removed

    # ------------------------------------------------------------ space
    def _check_space(self, what: str) -> None:
        checks.check_space(self.root, self.features, self.fps, self.expected_episode_s, what)

    # ------------------------------------------------------------ episodes
    @property
    def num_episodes(self) -> int:
        return len(self._rows)

    @property
    def in_episode(self) -> bool:
        return self._ep is not None

    def begin_episode(self, task: str, metadata: Mapping[str, Any] | None = None) -> int:
        self._check_open()
        if self._ep is not None:
            raise DatasetError("an episode is already in progress: end_episode() or discard_episode() first")
        if not task:
            raise DatasetError("an episode needs a task text (--task 'push the block')")
        metadata = checks.json_metadata(metadata, "episode")
        self._check_space("starting an episode")
        index = len(self._rows)
        header = {
            "episode_index": index,
            "task": task,
            "metadata": dict(metadata or {}),
            "started_at": _now(),
            "layout": staging.layout(self.features),
        }
        with lm.disk_errors("starting an episode", self.root):
            stage = staging.Stage(self.root, header)
            encoders = {}
            try:
                for k in self.video_keys:
                    h, w, _ = self.features[k].shape
                    encoders[k] = VideoEncoder(stage.dir / f"{k}.mp4", self.fps, w, h, self.codec)
            except Exception:
                for e in encoders.values():
                    e.abort()
                stage.remove()
                raise
        self._ep = {
            "index": index,
            "task": task,
            "metadata": dict(metadata or {}),
            "stage": stage,
            "encoders": encoders,
            "cols": {k: [] for k, f in self.features.items() if not f.is_video},
            "started_at": header["started_at"],
        }
        return index

    def add_frame(self, frame: Mapping[str, Any], timestamp_s: float) -> None:
        ep = self._ep
        if ep is None:
            raise DatasetError("add_frame outside an episode: call begin_episode(task=...) first")
        i = ep.get("n", 0)
        expected = i / self.fps
        if abs(float(timestamp_s) - expected) > TIMESTAMP_TOLERANCE_S:
            raise DatasetError(
                f"frame {i} has timestamp {timestamp_s:.6f} s, {float(timestamp_s) - expected:+.6f} s "
                f"off the {self.fps} Hz grid ({expected:.6f} s): the recorder must sample at exact "
                "multiples of 1/fps since the episode start"
            )
        missing = set(self.features) - set(frame)
        extra = set(frame) - set(self.features)
        if missing or extra:
            raise DatasetError(
                f"frame {i} keys differ from the features: missing {sorted(missing)}, unknown {sorted(extra)}"
            )
        values: dict[str, np.ndarray] = {}
        for k in ep["cols"]:
            v = np.asarray(frame[k], dtype=self.features[k].dtype).reshape(-1)
            if v.shape != tuple(self.features[k].shape):
                raise DatasetError(f"frame {i}: {k} has shape {v.shape}, the feature says {self.features[k].shape}")
            if v.dtype.kind == "f" and not np.all(np.isfinite(v)):
                raise DatasetError(f"frame {i}: {k} has non-finite values {v.tolist()}: check the sensor/bus read")
            values[k] = v
        for k in self.video_keys:
            img = np.asarray(frame[k])
            if img.shape != tuple(self.features[k].shape) or img.dtype != np.uint8:
                raise DatasetError(
                    f"frame {i}: {k} is {img.dtype} {img.shape}, the feature says uint8 {self.features[k].shape}"
                )
        with lm.disk_errors(f"staging frame {i}", self.root):
            try:
                ep["stage"].append(i, expected, values)
                for k in self.video_keys:
                    ep["encoders"][k].put(frame[k])
            except OSError:
                self.discard_episode()
                raise
        for k, v in values.items():
            ep["cols"][k].append(v)
        ep["n"] = i + 1

    def discard_episode(self) -> None:
        ep, self._ep = self._ep, None
        if ep is None:
            return
        for e in ep["encoders"].values():
            e.abort()
        ep["stage"].remove()

    def end_episode(self, success: bool = True, notes: str = "", metadata: Mapping[str, Any] | None = None) -> int:
        """Commit the episode; ``metadata`` is merged over what :meth:`begin_episode` was given
        (what is known only at the end, such as the recorder's quality counts)."""
        ep = self._ep
        if ep is None:
            raise DatasetError("end_episode without an episode: call begin_episode(task=...) first")
        if metadata:
            ep["metadata"] = {**ep["metadata"], **checks.json_metadata(metadata, "episode")}
        length = ep.get("n", 0)
        if length == 0:
            self.discard_episode()
            raise DatasetError("the episode has no frames and was discarded: add frames before end_episode")
        try:
            with lm.disk_errors(f"writing episode {ep['index']}", self.root):
                image_stats, videos = {}, {}
                for k, e in ep["encoders"].items():
                    e.finish()
                    image_stats[k] = e.stats.result()
                    videos[k] = ep["stage"].dir / f"{k}.committed.mp4"
                    copy_video(e.path, videos[k])  # a plain MP4: its header counts the frames
                ep["stage"].close()
                arrays = {k: np.stack(v) for k, v in ep["cols"].items()}
                index = self._commit(
                    task=ep["task"],
                    metadata=ep["metadata"],
                    arrays=arrays,
                    length=length,
                    image_stats=image_stats,
                    success=success,
                    notes=notes,
                    recovered=False,
                    videos=videos,
                )
        except BaseException:
            self.discard_episode()
            self._cleanup_orphans(len(self._rows))
            raise
        self._ep = None
        ep["stage"].remove()
        return index

    def _commit(
        self,
        *,
        task: str,
        metadata: Mapping[str, Any],
        arrays: Mapping[str, np.ndarray],
        length: int,
        image_stats: Mapping[str, st.Stats],
        success: bool,
        notes: str,
        recovered: bool,
        videos: Mapping[str, Path] | None = None,
    ) -> int:
        """Write one episode's files, then the metadata, info.json last. Returns its index."""
        index = len(self._rows)
        start = int(self.info["total_frames"])
        tasks = list(self._tasks)
        if task not in tasks:
            tasks.append(task)
        chunk, file = lm.chunk_file(index)
        for k, src in (videos or {}).items():
            dst = self.root / lm.VIDEO_PATH.format(video_key=k, chunk_index=chunk, file_index=file)
            dst.parent.mkdir(parents=True, exist_ok=True)
            lm.commit_file(src, dst)
        idx_cols = ef.index_columns(length, self.fps, index, start, tasks.index(task))
        table = ef.data_table(self.features, arrays, idx_cols)
        lm.write_parquet_atomic(self.root / lm.DATA_PATH.format(chunk_index=chunk, file_index=file), table)
        ep_stats = ef.episode_stats(self.features, arrays, idx_cols, image_stats)
        row = ef.episode_row(
            episode_index=index,
            task=task,
            length=length,
            fps=self.fps,
            start=start,
            video_keys=self.video_keys,
            ep_stats=ep_stats,
            success=success,
            notes=notes,
            metadata=metadata,
            recorded_at=_now(),
            recovered=recovered,
        )
        rows = [*self._rows, row]
        lm.write_parquet_atomic(self.root / lm.EPISODES_PATH, pa.Table.from_pylist(rows))
        if tasks != self._tasks:
            lm.write_parquet_atomic(self.root / lm.TASKS_PATH, lm.tasks_table(tasks))
        all_stats = st.aggregate_all(ef.row_stats(r) for r in rows)
        lm.write_json_atomic(self.root / lm.STATS_PATH, st.to_json(all_stats))
        info = dict(self.info)
        info["features"] = {k: dict(v) for k, v in self.info["features"].items()}
        for k in videos or {}:
            if "video.codec" not in info["features"][k].get("info", {}):
                dst = self.root / lm.VIDEO_PATH.format(video_key=k, chunk_index=chunk, file_index=file)
                info["features"][k]["info"] = {"video.fps": self.fps, **video_info(dst)}
        info.update(
            total_episodes=index + 1,
            total_frames=start + length,
            total_tasks=len(tasks),
            splits={"train": f"0:{index + 1}"},
        )
        lm.write_json_atomic(self.root / lm.INFO_PATH, info)  # the commit point
        self.info, self._rows, self._tasks = info, rows, tasks
        return index

    # ------------------------------------------------------------ close
    def _check_open(self) -> None:
        if self._closed:
            raise DatasetError(f"the writer of {self.root} is closed: open it again to record more")

    def close(self) -> None:
        if self._closed:
            return
        self.discard_episode()
        self._closed = True
        os.close(self._lock_fd)

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
