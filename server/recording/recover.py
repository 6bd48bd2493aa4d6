"""Recover the videos of an episode that a crash interrupted (staged in ``ROOT/.partial/``).

Each staged ``<key>.mp4`` is a fragmented MP4 (server.recording.video), readable up to its last
whole fragment. The episode keeps the frames that the numeric records *and every* video have:
``length = min(numeric frames, frames decodable from each video)``. Each video's first
``length`` frames are decoded and encoded again into a fresh staged file (a cut at an arbitrary
frame of a stream with references between frames cannot be a plain packet copy), which also
yields the image statistics the episode's metadata needs. Two decoding passes, so memory stays
one frame per camera however long the episode was.
"""

from __future__ import annotations

from pathlib import Path

import av

from server.recording.stats import Stats
from server.recording.video import VideoEncoder, read_frames


def readable_frames(path: Path) -> int:
    """How many frames of ``path`` decode (0 if none, or no such file)."""
    n = 0
    try:
        for _ in read_frames(path):
            n += 1
    except (OSError, av.error.FFmpegError, ValueError):
        pass  # the torn end of the last fragment: everything before it counts
    return n


def recover_videos(
    stage_dir: Path, video_keys: list[str], numeric_frames: int, fps: int, codec: str, sizes: dict[str, tuple[int, int]]
) -> tuple[int, dict[str, Path], dict[str, Stats]]:
    """(length, recovered video per key, image stats per key); length 0 when nothing is usable.

    ``sizes`` maps each key to its (width, height).
    """
    length = numeric_frames
    for k in video_keys:
        length = min(length, readable_frames(stage_dir / f"{k}.mp4"))
    if length <= 0:
        return 0, {}, {}
    videos, stats = {}, {}
    for k in video_keys:
        w, h = sizes[k]
        out = stage_dir / f"{k}.recovered.mp4"
        enc = VideoEncoder(out, fps, w, h, codec)
        try:
            for i, (_, img) in enumerate(read_frames(stage_dir / f"{k}.mp4")):
                if i >= length:
                    break
                enc.put(img)
            enc.finish()
        except BaseException:
            enc.abort()
            raise
        videos[k], stats[k] = out, enc.stats.result()
    return length, videos, stats
