"""One recorded episode as a timeline: time -> arm poses, traces, actions, camera frames.

No UI and no Zenoh here: :class:`EpisodeModel` is what the replay page (server/recording/replay_ui.py)
and the follower drive (server/recording/replay_drive.py) both read. The rig's feature layout
(server/recording/features.py) says which slice of each vector belongs to which arm; the
dataset must have been recorded with that layout (same joints in the same order).

Time ``t_s`` is seconds since the episode start; a time between frames shows the nearest frame.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from agents.config import RigConfig, load_rig
from server.recording import plugin_dataset
from server.recording.features import MODES, Layout, rig_layout
from server.recording.lerobot_meta import DatasetError
from server.recording.reader import Dataset

CAMERA_MAX_WIDTH_PX = 320
"""Camera frames are kept (as JPEG) at most this wide: a 60 s episode at 50 fps stays small in memory."""
JPEG_QUALITY = 80


@dataclass(frozen=True)
class ArmPose:
    """What the scene shows for one arm at one instant (bus order)."""

    q_rad: np.ndarray
    goal_position_rad: np.ndarray | None = None
    """A follower's commanded goal (the ``action``): the ghost."""


@dataclass(frozen=True)
class EpisodeInfo:
    index: int
    task: str
    success: bool | None
    mode: str
    length: int
    fps: int
    duration_s: float
    notes: str = ""
    recovered: bool = False
    recorded_at: str | None = None
    quality: str = ""
    """The recorder's counts of stale, late and faulted frames, and why it flagged the episode."""

    def markdown(self) -> str:
        ok = {True: "yes", False: "no", None: "?"}[self.success]
        lines = [
            f"**Episode {self.index}** · {self.task}",
            (
                f"success: **{ok}** · mode: **{self.mode.upper()}** · {self.length} frames · "
                f"{self.duration_s:.2f} s at {self.fps} fps"
            ),
        ]
        if self.recovered:
            lines.append("recovered after an interrupted recording")
        if self.quality:
            lines.append(f"frames: {self.quality}")
        if self.notes:
            lines.append(f"notes: {self.notes}")
        if self.recorded_at:
            lines.append(f"recorded {self.recorded_at}")
        return "  \n".join(lines)


def rig_for(dataset: Dataset, config: str | Path | None = None) -> RigConfig:
    """The rig that recorded ``dataset``: ``config`` if given, else the one its metadata names."""
    path = config or dataset.metadata.get("config")
    if not path and plugin_dataset.is_plugin_dataset(dataset):
        raise DatasetError(plugin_dataset.plugin_rig_hint(dataset))
    if not path:
        raise DatasetError(
            f"{dataset.root} does not say which rig config recorded it (meta/igbt.json has no "
            "metadata.config): pass --config RIG.toml"
        )
    if not Path(path).is_file():
        raise DatasetError(
            f"the rig config {path} (from {dataset.root}/meta/igbt.json) does not exist here: "
            "pass --config with the rig config the dataset was recorded with"
        )
    return load_rig(path)


def _check_layout(dataset: Dataset, layout: Layout, rig: RigConfig) -> None:
    ds = dataset.features
    problems = []
    for key, f in layout.features.items():
        if f.is_video:
            continue
        have = ds.get(key)
        if have is None:
            problems.append(f"{key} is missing")
        elif tuple(have.shape) != tuple(f.shape):
            problems.append(f"{key} has shape {tuple(have.shape)}, the rig's layout {tuple(f.shape)}")
        elif have.names and f.names and list(have.names) != list(f.names):
            problems.append(f"{key} names {list(have.names)}, the rig's {list(f.names)}")
    if problems:
        raise DatasetError(
            f"{dataset.root} was not recorded with the layout of rig {rig.name!r} "
            f"({rig.path}): "
            + "; ".join(problems)
            + ". Pass --config with the rig config the dataset was recorded with"
        )


class EpisodeModel:
    """The numeric frames of one episode, indexed by time."""

    def __init__(self, dataset: Dataset, episode: int, rig: RigConfig) -> None:
        self.dataset = dataset
        self.episode = episode
        self.rig = rig
        self.fps = dataset.fps
        self.from_plugin = plugin_dataset.is_plugin_dataset(dataset)
        """Written by lerobot-record through the igbt LeRobot plugin (server/recording/plugin_dataset.py)."""
        if self.from_plugin:
            self.layout, self.data, self.t_s = plugin_dataset.plugin_episode(dataset, episode, rig)
            self.n = len(self.t_s)
        else:
            self.layout = rig_layout(rig, force_action="action.effort" in dataset.features, camera_shapes={})
            _check_layout(dataset, self.layout, rig)
            frames = dataset.frames(episode)
            self.t_s = np.asarray(frames["timestamp"], dtype=float)
            self.n = len(self.t_s)
            if self.n == 0:
                raise DatasetError(f"episode {episode} of {dataset.root} has no frames")
            self.data = {
                k: np.asarray(frames[k], dtype=float).reshape(self.n, -1)
                for k, f in self.layout.features.items()
                if not f.is_video
            }
        self.duration_s = float(self.t_s[-1])
        ep = dataset.episodes[episode]
        mode_meta = (ep.get("metadata") or {}).get("mode")
        mode = str(mode_meta) if mode_meta else self._mode_name(self.data["observation.mode"][0, 0])
        tasks = ep.get("tasks") or [""]
        self.info = EpisodeInfo(
            index=episode,
            task=str(tasks[0]),
            success=ep.get("success"),
            mode=mode,
            length=self.n,
            fps=self.fps,
            duration_s=self.n / self.fps,
            notes=ep.get("notes") or "",
            recovered=bool(ep.get("recovered")),
            recorded_at=ep.get("recorded_at"),
            quality=quality_text((ep.get("metadata") or {}).get("quality")),
        )

    # -- time -------------------------------------------------------------------------------
    def index_at(self, t_s: float) -> int:
        """The frame nearest ``t_s`` (clamped to the episode)."""
        i = int(np.searchsorted(self.t_s, t_s))
        if i <= 0:
            return 0
        if i >= self.n:
            return self.n - 1
        return i if self.t_s[i] - t_s < t_s - self.t_s[i - 1] else i - 1

    def _vec(self, key: str, i: int, start: int, stop: int) -> np.ndarray:
        return self.data[key][i, start:stop].copy()

    def poses_at(self, t_s: float) -> dict[str, ArmPose]:
        """Arm name -> pose: followers at ``observation.state`` (ghost at ``action``), leaders at
        ``observation.leader.state``."""
        i = self.index_at(t_s)
        out = {}
        for ps in self.layout.pairs:
            out[ps.follower] = ArmPose(
                self._vec("observation.state", i, ps.start, ps.stop), self._vec("action", i, ps.start, ps.stop)
            )
            out[ps.leader] = ArmPose(self._vec("observation.leader.state", i, ps.start, ps.stop))
        return out

    def actions(self, i: int) -> dict[str, np.ndarray]:
        """Follower name -> the recorded goal positions (rad) of frame ``i``."""
        return {ps.follower: self._vec("action", i, ps.start, ps.stop) for ps in self.layout.pairs}

    def follower_path(self, follower: str) -> np.ndarray:
        """(n, joints) recorded ``action`` of one follower."""
        ps = next(p for p in self.layout.pairs if p.follower == follower)
        return self.data["action"][:, ps.start : ps.stop].copy()

    def mode_at(self, t_s: float) -> str:
        return self._mode_name(self.data["observation.mode"][self.index_at(t_s), 0])

    @staticmethod
    def _mode_name(v: float) -> str:
        if not np.isfinite(v):  # a dataset without the mode (the LeRobot plugin's)
            return plugin_dataset.NOT_RECORDED
        return MODES[int(np.clip(np.rint(v), 0, len(MODES) - 1))]

    # -- traces ---------------------------------------------------------------------------------
    def joint_choices(self) -> dict[str, tuple[str, int]]:
        """Dropdown label -> (pair name, joint index in the pair)."""
        out = {}
        names = self.layout.features["observation.state"].names
        if names is None:
            raise ValueError("the episode's observation.state has no joint names")
        for ps in self.layout.pairs:
            for k, name in enumerate(names[ps.start : ps.stop]):
                out[name] = (ps.pair, k)
        return out

    def column(self, pair: str, joint: int) -> int:
        ps = next(p for p in self.layout.pairs if p.pair == pair)
        if not 0 <= joint < ps.stop - ps.start:
            raise IndexError(f"pair {pair!r} has joints 0..{ps.stop - ps.start - 1}, not {joint}")
        return ps.start + joint

    def trace_series(self, pair: str, joint: int) -> dict[str, np.ndarray]:
        """Whole-episode series of one joint: gate, currents, feedforward, positions."""
        c = self.column(pair, joint)
        d = self.data
        return {
            "gate_a": np.abs(d["observation.gate"][:, c]),
            "leader_current_a": d["observation.leader.effort"][:, c],
            "follower_current_a": d["observation.effort"][:, c],
            "feedforward_a": d["observation.feedforward"][:, c],
            "leader_q_rad": d["observation.leader.state"][:, c],
            "follower_q_rad": d["observation.state"][:, c],
            "goal_q_rad": d["action"][:, c],
        }

    def trace_window(self, pair: str, joint: int, t_s: float, half_window_s: float) -> tuple[np.ndarray, ...]:
        """uPlot data (x first, x = time relative to ``t_s``) of the frames within +-``half_window_s``,
        with two extra samples at x = 0 that draw the cursor (the last series, on its own 0..1 scale).

        Series: x, gate +, gate -, leader current, follower current - feedforward, leader q,
        follower q, cursor (see :data:`server.recording.replay_ui.SERIES`).
        """
        s = self.trace_series(pair, joint)
        lo = int(np.searchsorted(self.t_s, t_s - half_window_s))
        hi = int(np.searchsorted(self.t_s, t_s + half_window_s, side="right"))
        t = self.t_s[lo:hi]
        ys = [
            s["gate_a"],
            -s["gate_a"],
            s["leader_current_a"],
            s["follower_current_a"] - s["feedforward_a"],
            s["leader_q_rad"],
            s["follower_q_rad"],
        ]
        k = int(np.searchsorted(t, t_s))
        x = np.concatenate([t[:k] - t_s, [0.0, 0.0], t[k:] - t_s])
        out = [x]
        for y in ys:
            at = float(np.interp(t_s, self.t_s, y))
            w = y[lo:hi]
            out.append(np.concatenate([w[:k], [at, at], w[k:]]))
        cursor = np.full(x.shape, np.nan)
        cursor[k], cursor[k + 1] = 0.0, 1.0
        out.append(cursor)
        return tuple(out)


class CameraFrames:
    """The frames of one camera of an episode, decoded once (in a thread) and kept as JPEG bytes.

    :meth:`frame_at` gives the decoded frame nearest a time, or None while none is decoded yet.
    """

    def __init__(self, dataset: Dataset, episode: int, key: str, max_width_px: int = CAMERA_MAX_WIDTH_PX) -> None:
        self.key = key
        self.name = key.removeprefix("observation.images.")
        self.max_width_px = max_width_px
        self._t: list[float] = []
        self._jpeg: list[bytes] = []
        self._lock = threading.Lock()
        self.error: str = ""
        self.done = threading.Event()
        self.shape: tuple[int, ...] | None = None
        self._source = (dataset, episode)
        self._thread = threading.Thread(target=self._decode, name=f"replay-decode-{self.name}", daemon=True)

    def start(self) -> CameraFrames:
        self._thread.start()
        return self

    def load(self) -> CameraFrames:
        """Decode every frame now (blocking)."""
        self._decode()
        return self

    def _decode(self) -> None:
        dataset, episode = self._source
        try:
            for t, img in dataset.video_frames(episode, self.key):
                h, w = img.shape[:2]
                if w > self.max_width_px:
                    img = cv2.resize(
                        img, (self.max_width_px, round(h * self.max_width_px / w)), interpolation=cv2.INTER_AREA
                    )
                ok, buf = cv2.imencode(".jpg", img[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                if not ok:
                    raise DatasetError(f"could not encode a frame of {self.key} as JPEG")
                with self._lock:
                    self.shape = img.shape
                    self._t.append(float(t))
                    self._jpeg.append(buf.tobytes())
        except Exception as exc:  # noqa: BLE001 - shown on the page instead of ending it
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.done.set()

    def __len__(self) -> int:
        with self._lock:
            return len(self._t)

    @property
    def memory_bytes(self) -> int:
        with self._lock:
            return sum(len(b) for b in self._jpeg)

    def index_at(self, t_s: float) -> int | None:
        with self._lock:
            if not self._t:
                return None
            t = self._t
            i = int(np.searchsorted(t, t_s))
            if i >= len(t):
                return len(t) - 1
            if i > 0 and t_s - t[i - 1] <= t[i] - t_s:
                return i - 1
            return i

    def jpeg_at(self, t_s: float) -> tuple[int, bytes] | None:
        i = self.index_at(t_s)
        if i is None:
            return None
        with self._lock:
            return i, self._jpeg[i]

    def frame_at(self, t_s: float) -> np.ndarray | None:
        """(H, W, 3) RGB uint8 nearest ``t_s`` (lossy: the kept JPEG), or None."""
        got = self.jpeg_at(t_s)
        if got is None:
            return None
        img = cv2.imdecode(np.frombuffer(got[1], dtype=np.uint8), cv2.IMREAD_COLOR)
        if img is None:  # not a JPEG OpenCV can read
            return None
        return img[..., ::-1].copy()


def load_episode(
    dataset: Dataset, episode: int, config: str | Path | None = None
) -> tuple[EpisodeModel, list[CameraFrames]]:
    """The model of ``episode`` and its cameras (not yet decoding: call ``start()``)."""
    rig = rig_for(dataset, config)
    model = EpisodeModel(dataset, episode, rig)
    cams = [CameraFrames(dataset, episode, key) for key in dataset.video_keys]
    return model, cams


def quality_text(quality: Any) -> str:
    """One line from an episode's ``metadata["quality"]`` (server/recording/quality.py); empty
    for an episode recorded before the counts were stored."""
    if not isinstance(quality, dict):
        return ""
    try:
        share = float(quality.get("stale_fraction", 0.0))
        text = (
            f"{int(quality.get('stale_frames', 0))} stale ({share:.0%}), {int(quality.get('late_frames', 0))} late, "
            f"{int(quality.get('fault_frames', 0))} faulted"
        )
    except (TypeError, ValueError):
        return ""
    reasons = quality.get("reasons")
    if quality.get("flagged") and isinstance(reasons, list) and reasons:
        text += " · **flagged**: " + "; ".join(str(r) for r in reasons)
    return text


def describe(model: EpisodeModel) -> dict[str, Any]:
    """A short summary (for the terminal)."""
    i = model.info
    return {
        "episode": i.index,
        "task": i.task,
        "success": i.success,
        "mode": i.mode,
        "frames": i.length,
        "fps": i.fps,
        "duration_s": round(i.duration_s, 3),
        "rig": model.rig.name,
    }
