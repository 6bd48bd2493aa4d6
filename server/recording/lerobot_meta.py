"""LeRobotDataset v3.0 layout facts, the feature spec, and durable file writes.

The layout (learned from lerobot 0.4.4, written by our own code):

    meta/info.json                          codebase_version "v3.0", fps, features, totals, path templates
    meta/stats.json                         per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
    meta/tasks.parquet                      pandas frame: index = task text, column task_index
    meta/episodes/chunk-000/file-000.parquet  one row per episode (indices, video spans, stats/...)
    data/chunk-CCC/file-FFF.parquet         one file per episode here (file index = episode % chunks_size)
    videos/KEY/chunk-CCC/file-FFF.mp4       one file per episode and camera
    meta/igbt.json                          our dataset-level metadata (LeRobot ignores it)

Every file is written to a hidden temporary name in its own directory, fsynced, then renamed
(``os.replace``) and the directory fsynced; ``meta/info.json`` is written last and its totals are
the commit point.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import msgspec
import pyarrow as pa
import pyarrow.parquet as pq

from agents.errors import IgbtError

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
IGBT_PATH = "meta/igbt.json"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
PARTIAL_DIR = ".partial"
TMP_PREFIX = ".tmp-"
# Columns LeRobot adds to every frame (scalars, shape (1,)).
INDEX_FEATURES: dict[str, str] = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}
NUMERIC_DTYPES = ("float32", "float64", "int64", "int32", "bool")


class DatasetError(IgbtError):
    """A dataset refused an operation; the message says what was wrong and what to do."""


class Feature(msgspec.Struct, frozen=True):
    """One recorded key: a numeric vector (``shape=(n,)``) or a video (``dtype="video"``, (H, W, 3))."""

    dtype: str
    shape: tuple[int, ...]
    names: list[str] | None = None

    @property
    def is_video(self) -> bool:
        return self.dtype == "video"


def validate_features(features: Mapping[str, Feature]) -> None:
    """Refuse a feature spec LeRobot could not load or we could not write."""
    if not features:
        raise DatasetError("no features given: pass at least one numeric feature (e.g. 'action')")
    for key, ft in features.items():
        if key in INDEX_FEATURES:
            raise DatasetError(f"feature {key!r} is reserved by LeRobot: rename it")
        shape = tuple(ft.shape)
        if ft.is_video:
            if len(shape) != 3 or shape[2] != 3 or min(shape) <= 0:
                raise DatasetError(f"video feature {key!r} has shape {shape}: use (height, width, 3)")
            if shape[0] % 2 or shape[1] % 2:
                raise DatasetError(
                    f"video feature {key!r} is {shape[1]}x{shape[0]} px: yuv420p needs "
                    "even width and height; crop or resize the camera by one pixel"
                )
            continue
        if ft.dtype not in NUMERIC_DTYPES:
            raise DatasetError(f"feature {key!r} has dtype {ft.dtype!r}: use one of {NUMERIC_DTYPES} or 'video'")
        if len(shape) != 1 or shape[0] <= 0:
            raise DatasetError(f"numeric feature {key!r} has shape {shape}: use a vector shape (n,)")
        if ft.names is not None and len(ft.names) != shape[0]:
            raise DatasetError(
                f"feature {key!r} has {len(ft.names)} names for {shape[0]} dimensions: give one name per dimension"
            )


def feature_to_info(ft: Feature, fps: int, video_info: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``meta/info.json`` entry of one feature."""
    out: dict[str, Any] = {"dtype": ft.dtype, "shape": list(ft.shape), "names": ft.names}
    if ft.is_video:
        out["info"] = {"video.fps": fps, **(video_info or {})}
    return out


def feature_from_info(entry: Mapping[str, Any]) -> Feature:
    return Feature(dtype=entry["dtype"], shape=tuple(entry["shape"]), names=entry.get("names"))


def info_user_features(info: Mapping[str, Any]) -> dict[str, Feature]:
    """The features of an info.json, less LeRobot's index columns."""
    return {k: feature_from_info(v) for k, v in info["features"].items() if k not in INDEX_FEATURES}


def feature_mismatches(
    existing: Mapping[str, Feature], fps_existing: int, wanted: Mapping[str, Feature], fps_wanted: int
) -> list[str]:
    """Human lines naming every difference between a dataset's features and the ones asked for."""
    lines: list[str] = []
    if int(fps_existing) != int(fps_wanted):
        lines.append(f"fps: dataset has {fps_existing}, recorder asks {fps_wanted}")
    for key in sorted(set(existing) - set(wanted)):
        lines.append(f"{key}: in the dataset, not recorded now")
    for key in sorted(set(wanted) - set(existing)):
        lines.append(f"{key}: recorded now, not in the dataset")
    for key in sorted(set(existing) & set(wanted)):
        a, b = existing[key], wanted[key]
        if a.dtype != b.dtype:
            lines.append(f"{key}: dtype {a.dtype} in the dataset, {b.dtype} now")
        if tuple(a.shape) != tuple(b.shape):
            lines.append(f"{key}: shape {tuple(a.shape)} in the dataset, {tuple(b.shape)} now")
        if not a.is_video and list(a.names or []) != list(b.names or []):
            lines.append(f"{key}: names {a.names} in the dataset, {b.names} now")
    return lines


def arrow_type(ft: Feature) -> pa.DataType:
    """Arrow type of a numeric feature's data column, as `datasets` maps LeRobot's features."""
    scalar = pa.from_numpy_dtype(ft.dtype) if ft.dtype != "bool" else pa.bool_()
    if tuple(ft.shape) == (1,):
        return scalar
    return pa.list_(scalar, ft.shape[0])


def chunk_file(episode_index: int) -> tuple[int, int]:
    """(chunk_index, file_index) of an episode's data and video files: one file per episode."""
    return episode_index // CHUNKS_SIZE, episode_index % CHUNKS_SIZE


# ---------------------------------------------------------------- durable writes


@contextlib.contextmanager
def disk_errors(what: str, root: Path) -> Iterator[None]:
    """Turn the OS's disk errors into a DatasetError that says what to do."""
    try:
        yield
    except DatasetError:
        raise
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise DatasetError(
                f"disk full while {what} in {root}: free space on that disk (or record to "
                "another --dataset path); the episodes already finished are intact"
            ) from exc
        if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
            raise DatasetError(
                f"cannot write {root} while {what} ({exc.strerror}): choose a writable "
                "--dataset path or fix its permissions"
            ) from exc
        raise DatasetError(f"{what} in {root} failed: {exc}; the episodes already finished are intact") from exc


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def tmp_path_for(path: Path) -> Path:
    """A hidden temporary name beside ``path`` that LeRobot's ``*/*.parquet`` globs never match."""
    return path.parent / f"{TMP_PREFIX}{path.name}.{os.getpid()}"


def commit_file(tmp: Path, path: Path) -> None:
    """fsync ``tmp``, rename it onto ``path`` and fsync the directory."""
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    fsync_dir(path.parent)


def write_bytes_atomic(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_for(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        commit_file(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_json_atomic(path: Path, obj: Any) -> None:
    write_bytes_atomic(path, (json.dumps(obj, indent=4, ensure_ascii=False) + "\n").encode())


def write_parquet_atomic(path: Path, table: pa.Table) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = tmp_path_for(path)
    try:
        pq.write_table(table, tmp, compression="snappy")
        commit_file(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def tasks_table(tasks: list[str]) -> pa.Table:
    """``meta/tasks.parquet`` as pandas would write it (index = task text), without needing pandas."""
    table = pa.table(
        {"task_index": pa.array(range(len(tasks)), pa.int64()), "__index_level_0__": pa.array(tasks, pa.string())}
    )
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def read_tasks(path: Path) -> list[str]:
    table = pq.read_table(path)
    names = (
        table.column("__index_level_0__").to_pylist()
        if "__index_level_0__" in table.column_names
        else table.column("task").to_pylist()
    )
    order = table.column("task_index").to_pylist()
    return [t for _, t in sorted(zip(order, names))]
