"""Read a LeRobotDataset v3.0 from local disk: metadata, per-episode frames and video frames.

Only what ``meta/info.json`` commits is read: episode rows and files beyond its totals (left by a
crash mid-commit) are ignored, so a reader never sees a half-written episode.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from server.recording import lerobot_meta as lm
from server.recording import stats as st
from server.recording.lerobot_meta import DatasetError, Feature
from server.recording.video import read_frames


def _column_to_numpy(col: pa.ChunkedArray) -> np.ndarray:
    arr = col.combine_chunks()
    if isinstance(arr.type, pa.FixedSizeListType):
        return arr.flatten().to_numpy(zero_copy_only=False).reshape(len(arr), arr.type.list_size)
    if isinstance(arr.type, (pa.ListType, pa.LargeListType)):
        return np.stack([np.asarray(v) for v in arr.to_pylist()])
    return arr.to_numpy(zero_copy_only=False)


class Dataset:
    """A dataset on disk. ``episodes`` are dicts of the episodes-parquet columns (less ``stats/``)
    plus ``success``, ``notes``, ``metadata`` (dict), ``recorded_at``, ``recovered``."""

    def __init__(self, root: Path) -> None:
        self.root = root
        try:
            self.info: dict[str, Any] = json.loads((root / lm.INFO_PATH).read_text())
        except FileNotFoundError as exc:
            raise DatasetError(f"{root} is not a LeRobot dataset (no {lm.INFO_PATH}): check the path") from exc
        except ValueError as exc:
            raise DatasetError(f"{root / lm.INFO_PATH} is not valid JSON ({exc}): restore it from a backup") from exc
        if self.info.get("codebase_version") != lm.CODEBASE_VERSION:
            raise DatasetError(
                f"{root} is LeRobot {self.info.get('codebase_version')}; this reader reads "
                f"{lm.CODEBASE_VERSION}: convert it with LeRobot's converter"
            )
        n = int(self.info["total_episodes"])
        ep_path = root / lm.EPISODES_PATH
        rows = pq.read_table(ep_path).to_pylist() if n and ep_path.exists() else []
        rows = sorted((r for r in rows if r["episode_index"] < n), key=lambda r: r["episode_index"])
        if len(rows) != n:
            raise DatasetError(
                f"{ep_path} has {len(rows)} of the {n} episodes info.json commits: the "
                "dataset is damaged; restore meta/ from a backup"
            )
        self.episode_stats = [{k: np.asarray(v) for k, v in r.items() if k.startswith("stats/")} for r in rows]
        self.episodes: list[dict[str, Any]] = []
        for r in rows:
            ep = {k: v for k, v in r.items() if not k.startswith("stats/")}
            ep["success"] = r.get("igbt/success")
            ep["notes"] = r.get("igbt/notes", "")
            ep["metadata"] = json.loads(r["igbt/metadata"]) if r.get("igbt/metadata") else {}
            ep["recorded_at"] = r.get("igbt/recorded_at")
            ep["recovered"] = bool(r.get("igbt/recovered", False))
            self.episodes.append(ep)
        tasks_path = root / lm.TASKS_PATH
        self.tasks: list[str] = lm.read_tasks(tasks_path) if tasks_path.exists() else []
        stats_path = root / lm.STATS_PATH
        self.stats = st.from_json(json.loads(stats_path.read_text())) if stats_path.exists() else {}
        igbt_path = root / lm.IGBT_PATH
        self.igbt: dict[str, Any] = json.loads(igbt_path.read_text()) if igbt_path.exists() else {}
        self.metadata: dict[str, Any] = self.igbt.get("metadata", {})

    @property
    def fps(self) -> int:
        return int(self.info["fps"])

    @property
    def num_frames(self) -> int:
        return int(self.info["total_frames"])

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def robot_type(self) -> str | None:
        return self.info.get("robot_type")

    @property
    def features(self) -> dict[str, Feature]:
        """The recorded features, less LeRobot's index columns."""
        return lm.info_user_features(self.info)

    @property
    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f.is_video]

    def _episode(self, episode_index: int) -> dict[str, Any]:
        if not 0 <= episode_index < len(self.episodes):
            raise DatasetError(
                f"episode {episode_index} is not in {self.root} (it has episodes "
                f"0..{len(self.episodes) - 1}): `igbt dataset info {self.root}` lists them"
            )
        return self.episodes[episode_index]

    def frames(self, episode_index: int) -> dict[str, np.ndarray]:
        """Numeric features and timestamp / frame_index / episode_index / index / task_index of an episode."""
        ep = self._episode(episode_index)
        path = self.root / lm.DATA_PATH.format(chunk_index=ep["data/chunk_index"], file_index=ep["data/file_index"])
        table = pq.read_table(path)
        table = table.filter(pc.equal(table.column("episode_index"), episode_index))
        return {name: _column_to_numpy(table.column(name)) for name in table.column_names}

    def video_path(self, episode_index: int, key: str) -> Path:
        ep = self._episode(episode_index)
        if key not in self.video_keys:
            raise DatasetError(f"{key!r} is not a video feature of {self.root}: it has {self.video_keys}")
        return self.root / lm.VIDEO_PATH.format(
            video_key=key, chunk_index=ep[f"videos/{key}/chunk_index"], file_index=ep[f"videos/{key}/file_index"]
        )

    def video_frames(self, episode_index: int, key: str) -> Iterator[tuple[float, np.ndarray]]:
        """(timestamp in s since the episode start, (H, W, 3) uint8) for each frame of the episode."""
        ep = self._episode(episode_index)
        start = float(ep[f"videos/{key}/from_timestamp"])
        end = float(ep[f"videos/{key}/to_timestamp"])
        half = 0.5 / self.fps
        for t, img in read_frames(self.video_path(episode_index, key)):
            if start - half <= t < end - half:
                yield t - start, img


def open_dataset(root: str | Path) -> Dataset:
    return Dataset(Path(root))
