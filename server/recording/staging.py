"""The episode in progress, staged in ``ROOT/.partial/`` where LeRobot never looks.

``episode.json`` (written atomically at begin) says which episode, task and record layout;
``frames.bin`` gets one fixed-size record per frame, appended with one ``write`` each (it
survives a SIGKILL of the writer; nothing is fsynced per frame): a header (magic, frame index,
CRC32 of the payload) then the timestamp and every numeric feature in its dtype. A crash leaves
a prefix of whole, CRC-checked records, which is what recovery trusts. Video goes to
``<key>.mp4`` beside them as a fragmented MP4 that stays readable up to its last fragment;
recovery keeps the frames the records and every video have (server/recording/recover.py).
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from server.recording import lerobot_meta as lm
from server.recording.lerobot_meta import Feature

MAGIC = 0x49474254  # "IGBT"
HEADER = struct.Struct("<III")


def layout(features: Mapping[str, Feature]) -> list[tuple[str, str, int]]:
    return [(k, ft.dtype, int(ft.shape[0])) for k, ft in features.items() if not ft.is_video]


def record_size(lay: list[tuple[str, str, int]]) -> int:
    return HEADER.size + 8 + sum(np.dtype(dt).itemsize * n for _, dt, n in lay)


class Stage:
    """Writes the staged episode; ``Stage.load`` reads what a crash left."""

    def __init__(self, root: Path, header: dict[str, Any]) -> None:
        self.dir = root / lm.PARTIAL_DIR
        if self.dir.exists():
            shutil.rmtree(self.dir)
        self.dir.mkdir(parents=True)
        lm.write_json_atomic(self.dir / "episode.json", header)
        self.layout = [tuple(x) for x in header["layout"]]
        self._fd = os.open(self.dir / "frames.bin", os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)

    def append(self, frame_index: int, timestamp_s: float, values: Mapping[str, np.ndarray]) -> None:
        payload = struct.pack("<d", timestamp_s) + b"".join(
            np.ascontiguousarray(values[k], dtype=dt).tobytes() for k, dt, _ in self.layout
        )
        os.write(self._fd, HEADER.pack(MAGIC, frame_index, zlib.crc32(payload)) + payload)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def remove(self) -> None:
        self.close()
        shutil.rmtree(self.dir, ignore_errors=True)


def load(root: Path) -> tuple[dict[str, Any] | None, np.ndarray, dict[str, np.ndarray]]:
    """(header or None, timestamps, numeric arrays) of the valid records a crash left."""
    d = root / lm.PARTIAL_DIR
    try:
        header = json.loads((d / "episode.json").read_text())
        lay = [tuple(x) for x in header["layout"]]
        raw = (d / "frames.bin").read_bytes()
    except (OSError, ValueError, KeyError):
        return None, np.zeros(0), {}
    size = record_size(lay)
    ts: list[float] = []
    cols: dict[str, list[np.ndarray]] = {k: [] for k, _, _ in lay}
    for i in range(len(raw) // size):
        rec = raw[i * size : (i + 1) * size]
        magic, index, crc = HEADER.unpack_from(rec)
        payload = rec[HEADER.size :]
        if magic != MAGIC or index != i or zlib.crc32(payload) != crc:
            break
        ts.append(struct.unpack_from("<d", payload)[0])
        off = 8
        for k, dt, n in lay:
            nbytes = np.dtype(dt).itemsize * n
            cols[k].append(np.frombuffer(payload[off : off + nbytes], dtype=dt))
            off += nbytes
    arrays = {k: (np.stack(v) if v else np.zeros((0, n), dtype=dt)) for (k, dt, n), v in zip(lay, cols.values())}
    return header, np.asarray(ts, dtype=np.float64), arrays
