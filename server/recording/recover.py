"""Recover the videos of an episode that a crash interrupted (staged in ``ROOT/.partial/``).

Each staged ``<key>.mp4`` is a fragmented MP4 (server.recording.video), readable up to its last
whole fragment; the numeric records may be ahead of the videos (frames still in an encoder's
queue or lookahead) or behind them. The episode keeps the frames that the records *and every*
video have: ``length_frames = min(records, frames decodable from each video)``. Each video's
first ``length_frames`` packets are copied into a plain MP4 (``copy_video``: no second lossy
encode, and a header that counts the frames, which LeRobot's decoder relies on). The copies are
then decoded again: the episode is as long as what a decoder reads back from them (a shorter
read cuts every video again), and that pass yields the image statistics the metadata needs,
one frame per camera in memory however long the episode was.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import av

from server.recording.stats import ImageStats, Stats
from server.recording.video import copy_video, header_frames


def readable_frames(path: Path, stats: ImageStats | None = None) -> int:
    """How many frames of ``path`` decode (0 if none, or no such file); each goes to ``stats``.

    A kill can tear the last packet (the demuxer flags it corrupt). Decoding stops before it and
    then drains the decoder, which holds a few frames in flight: fed the torn packet, its error
    would lose them too (2 whole frames with libdav1d here).
    """
    n = 0
    try:
        with av.open(str(path)) as container:
            stream = container.streams.video[0]
            for frame in _whole_frames(container, stream):
                if stats is not None:
                    stats.add(frame.to_ndarray(format="rgb24"))
                n += 1
    except (OSError, av.error.FFmpegError, ValueError):
        pass  # a packet the demuxer did not flag fails to decode: everything before it counts
    return n


def _whole_frames(container: av.container.InputContainer, stream: av.VideoStream) -> Iterator[av.VideoFrame]:
    decoder = stream.codec_context
    for packet in container.demux(stream):
        if packet.size == 0 or packet.is_corrupt:  # the end of the file, or a packet the kill tore
            break
        yield from decoder.decode(packet)
    yield from decoder.decode(None)  # drain the frames in flight


def recover_videos(
    stage_dir: Path, video_keys: list[str], numeric_frames: int
) -> tuple[int, dict[str, Path], dict[str, Stats]]:
    """(length in frames, recovered video per key, image stats per key); length 0 when nothing is usable."""
    length_frames = min([numeric_frames] + [readable_frames(stage_dir / f"{k}.mp4") for k in video_keys])
    videos = {k: stage_dir / f"{k}.recovered.mp4" for k in video_keys}
    while length_frames > 0:
        image_stats = {k: ImageStats() for k in video_keys}
        held_frames = length_frames
        for k in video_keys:
            copied_frames = copy_video(stage_dir / f"{k}.mp4", videos[k], length_frames)
            decoded_frames = readable_frames(videos[k], image_stats[k])
            held_frames = min(held_frames, copied_frames, decoded_frames, header_frames(videos[k]))
        if held_frames == length_frames:
            return length_frames, videos, {k: s.result() for k, s in image_stats.items()}
        length_frames = held_frames  # a copy reads back shorter: cut every video to that
    return 0, {}, {}
