"""Turning one finished episode into its LeRobot files: the data table and the episodes row."""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa

from server.recording import lerobot_meta as lm
from server.recording import stats as st
from server.recording.lerobot_meta import Feature


def index_columns(length: int, fps: int, episode_index: int, start: int, task_index: int) -> dict[str, np.ndarray]:
    frame_index = np.arange(length, dtype=np.int64)
    return {
        "timestamp": (frame_index / fps).astype(np.float32),
        "frame_index": frame_index,
        "episode_index": np.full(length, episode_index, dtype=np.int64),
        "index": np.arange(start, start + length, dtype=np.int64),
        "task_index": np.full(length, task_index, dtype=np.int64),
    }


def data_table(
    features: Mapping[str, Feature], arrays: Mapping[str, np.ndarray], index_cols: Mapping[str, np.ndarray]
) -> pa.Table:
    cols: dict[str, pa.Array] = {}
    for key, ft in features.items():
        if ft.is_video:
            continue
        a = np.ascontiguousarray(arrays[key], dtype=ft.dtype)
        typ = lm.arrow_type(ft)
        if isinstance(typ, pa.FixedSizeListType):
            cols[key] = pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1)), ft.shape[0])
        else:
            cols[key] = pa.array(a.reshape(-1), type=typ)
    for key, a in index_cols.items():
        cols[key] = pa.array(a)
    return pa.table(cols)


def episode_stats(
    features: Mapping[str, Feature],
    arrays: Mapping[str, np.ndarray],
    index_cols: Mapping[str, np.ndarray],
    image_stats: Mapping[str, st.Stats],
) -> dict[str, st.Stats]:
    out: dict[str, st.Stats] = {}
    for key, ft in features.items():
        out[key] = image_stats[key] if ft.is_video else st.numeric_stats(arrays[key])
    for key, a in index_cols.items():
        out[key] = st.numeric_stats(a)
    return out


def episode_row(
    *,
    episode_index: int,
    task: str,
    length: int,
    fps: int,
    start: int,
    video_keys: list[str],
    ep_stats: Mapping[str, st.Stats],
    success: bool,
    notes: str,
    metadata: Mapping[str, Any],
    recorded_at: str,
    recovered: bool,
) -> dict[str, Any]:
    chunk, file = lm.chunk_file(episode_index)
    row: dict[str, Any] = {
        "episode_index": episode_index,
        "tasks": [task],
        "length": length,
        "data/chunk_index": chunk,
        "data/file_index": file,
        "dataset_from_index": start,
        "dataset_to_index": start + length,
    }
    for key in video_keys:
        row[f"videos/{key}/chunk_index"] = chunk
        row[f"videos/{key}/file_index"] = file
        row[f"videos/{key}/from_timestamp"] = 0.0
        row[f"videos/{key}/to_timestamp"] = length / fps
    row["meta/episodes/chunk_index"] = 0
    row["meta/episodes/file_index"] = 0
    for key, s in ep_stats.items():
        for name, value in s.items():
            row[f"stats/{key}/{name}"] = np.asarray(value).tolist()
    row["igbt/success"] = bool(success)
    row["igbt/notes"] = notes
    row["igbt/metadata"] = json.dumps(dict(metadata), sort_keys=True)
    row["igbt/recorded_at"] = recorded_at
    row["igbt/duration_s"] = length / fps
    row["igbt/recovered"] = bool(recovered)
    return row


def row_stats(row: Mapping[str, Any]) -> dict[str, st.Stats]:
    out: dict[str, st.Stats] = {}
    for col, value in row.items():
        if col.startswith("stats/"):
            key, name = col[len("stats/") :].rsplit("/", 1)
            out.setdefault(key, {})[name] = np.asarray(value)
    return out
