"""Up-front checks of the dataset writer: a writable path, enough free disk, JSON metadata."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from server.recording import lerobot_meta as lm
from server.recording.lerobot_meta import DatasetError, Feature

MIN_FREE_BYTES = 64 * 1024 * 1024


def json_metadata(metadata: Mapping[str, Any] | None, what: str) -> dict[str, Any]:
    """A copy of ``metadata`` that is known to be JSON (checked now, not when the episode is saved)."""
    try:
        return json.loads(json.dumps(dict(metadata or {})))
    except (TypeError, ValueError) as exc:
        raise DatasetError(
            f"{what} metadata is not JSON-serialisable ({exc}): pass str/int/float/bool/list/dict values"
        ) from exc


def probe_writable(root: Path) -> None:
    """Create ``root`` and a file in it (as root, permission bits say nothing: try it)."""
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / f"{lm.TMP_PREFIX}probe.{os.getpid()}"
        probe.write_bytes(b"x")
        probe.unlink()
    except OSError as exc:
        raise DatasetError(
            f"cannot write the dataset at {root} ({exc.strerror or exc}): choose a writable "
            "--dataset path (a directory you own on a disk with space)"
        ) from exc


def check_space(root: Path, features: Mapping[str, Feature], fps: int, expected_episode_s: float, what: str) -> None:
    """Refuse when the disk has less than twice a generous estimate of one episode (or 64 MB)."""
    per_frame: float = sum(np.dtype(f.dtype).itemsize * f.shape[0] * 3 for f in features.values() if not f.is_video)
    per_frame += sum(f.shape[0] * f.shape[1] * 3 / 20 for f in features.values() if f.is_video)
    need = max(MIN_FREE_BYTES, 2 * (per_frame + 64) * fps * expected_episode_s)
    free = shutil.disk_usage(root).free
    if free < need:
        raise DatasetError(
            f"only {free / 1e6:.0f} MB free on the disk of {root} while {what}; an episode "
            f"of {expected_episode_s:.0f} s needs about {need / 1e6:.0f} MB: free space or "
            "choose another --dataset path"
        )
