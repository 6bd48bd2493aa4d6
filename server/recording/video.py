"""MP4 video for dataset cameras, with PyAV: a background encoder per camera and a frame reader.

Frames get ``pts = frame_index`` in a ``1/fps`` time base, so each frame's presentation time is
exactly ``frame_index / fps``, the timestamp LeRobot asks its decoder for. The encoder runs in
its own thread behind a bounded queue so ``add_frame`` costs a copy, not an encode (PyAV
releases the GIL while encoding); a full queue blocks the caller rather than dropping frames.

The encoder writes a *fragmented* MP4 (a fragment per keyframe, flushed per packet), so the
file of an episode in progress stays readable up to its last fragment when the recorder is
killed: that is what lets a crashed episode with video be recovered. The committed file is a
packet copy of it into a plain MP4 (``copy_video``), whose header counts the frames: a
fragmented MP4's header has no count, and LeRobot's decoder (torchcodec, seek_mode
"approximate") then takes ``int(fps * duration)`` frames, which floating point cuts one short
for some lengths (at 50 fps: 29, 57, 58, 113-116, ... frames), so the last frame was unreadable.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path

import av

os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner to stderr unless told
import numpy as np

from server.recording.stats import ImageStats

# LeRobot's default codec first; h264 where PyAV's build lacks SVT-AV1.
CODEC_PREFERENCE = ("libsvtav1", "libx264", "mpeg4")
PIX_FMT = "yuv420p"
# Keyframe every GOP frames (LeRobot uses 2 for fast random access while training).
GOP = 2
CRF = 30
QUEUE_FRAMES = 64
FRAGMENTED = {"movflags": "frag_keyframe+empty_moov+default_base_moof", "flush_packets": "1"}
"""Muxer options of the staged file: readable after a crash up to its last fragment."""


def pick_codec(preferred: str | None = None) -> str:
    """The first encoder PyAV's build has, from ``preferred`` then CODEC_PREFERENCE."""
    for name in ((preferred,) if preferred else ()) + CODEC_PREFERENCE:
        try:
            av.codec.Codec(name, "w")
            return name
        except Exception:  # noqa: BLE001 - PyAV raises several types for a missing codec
            continue
    raise RuntimeError("PyAV has none of the encoders " + ", ".join(CODEC_PREFERENCE))


def codec_options(codec: str) -> dict[str, str]:
    opts = {"g": str(GOP)}
    if codec == "libsvtav1":
        opts.update(crf=str(CRF), preset="12")
    elif codec == "libx264":
        # No B-frames: with them the first frame's presentation time is delayed by a frame, and
        # a fragmented MP4 has no edit list to take it back (LeRobot asks for frame i at i / fps).
        opts.update(crf=str(CRF), preset="veryfast", bf="0")
    return opts


_STOP = object()


class VideoEncoder:
    """Encodes (H, W, 3) uint8 frames to an MP4 in a background thread; also gathers image stats."""

    def __init__(self, path: Path, fps: int, width: int, height: int, codec: str) -> None:
        self.path = path
        self.stats = ImageStats()
        self.frames = 0
        self.error: BaseException | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self._container = av.open(str(path), mode="w", format="mp4", options=FRAGMENTED)
        stream = self._container.add_stream(codec, rate=fps, options=codec_options(codec))
        if not isinstance(stream, av.VideoStream):
            self._container.close()
            raise ValueError(f"{codec!r} is not a video codec")
        stream.width, stream.height, stream.pix_fmt = width, height, PIX_FMT
        stream.time_base = Fraction(1, fps)
        self._stream = stream
        self._thread = threading.Thread(target=self._run, name=f"encode-{path.name}", daemon=True)
        self._thread.start()

    def put(self, frame: np.ndarray) -> None:
        if self.error is not None:
            raise self.error
        self._queue.put(np.array(frame, dtype=np.uint8, copy=True))

    def _run(self) -> None:
        index = 0
        try:
            while True:
                item = self._queue.get()
                if item is _STOP:
                    break
                if self.error is not None:
                    continue
                self.stats.add(item)
                vf = av.VideoFrame.from_ndarray(item, format="rgb24")
                vf.pts = index
                index += 1
                for packet in self._stream.encode(vf):
                    self._container.mux(packet)
            if self.error is None:
                for packet in self._stream.encode():
                    self._container.mux(packet)
            self.frames = index
        except BaseException as exc:  # noqa: BLE001 - handed to the caller by finish()/put()
            self.error = exc
            while True:  # drain so a blocked put() can return
                try:
                    if self._queue.get_nowait() is _STOP:
                        break
                except queue.Empty:
                    break
        finally:
            try:
                self._container.close()
            except BaseException as exc:  # noqa: BLE001
                self.error = self.error or exc

    def finish(self) -> int:
        """Flush and close the file; returns the number of frames, raises the encoder's error."""
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join()
        if self.error is not None:
            raise self.error
        return self.frames

    def abort(self) -> None:
        """Stop without caring about the file (it is deleted by the caller)."""
        self.error = self.error or RuntimeError("aborted")
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join()


def copy_video(src: Path, dst: Path, max_frames: int | None = None) -> int:
    """Copy the first ``max_frames`` (all when None) frames of ``src`` into a plain MP4 ``dst``.

    A packet copy, so no generation loss. Our streams present every frame in decoding order (no
    B-frames; an AV1 temporal unit is one shown frame), so the first n packets decode to the
    first n frames however the cut falls. Returns the number of frames (packets) written, which
    ``dst``'s header then states.
    """
    frames = 0
    with av.open(str(src)) as source, av.open(str(dst), mode="w", format="mp4") as out:
        stream = source.streams.video[0]
        copy = out.add_stream_from_template(stream, opaque=True)
        for packet in source.demux(stream):
            if packet.size == 0:  # the demuxer's end-of-stream marker
                continue
            packet.stream = copy
            out.mux(packet)
            frames += 1
            if frames == max_frames:  # before demuxing further: what follows may be a torn end
                break
    return frames


def header_frames(path: Path) -> int:
    """The frame count the file's header states (0 when it states none, as a fragmented MP4)."""
    with av.open(str(path)) as container:
        return int(container.streams.video[0].frames)


def read_frames(path: Path) -> Iterator[tuple[float, np.ndarray]]:
    """(presentation time in s, (H, W, 3) uint8 RGB) for every frame of a video file."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            yield float(frame.pts * stream.time_base), frame.to_ndarray(format="rgb24")


def video_info(path: Path) -> dict[str, object]:
    """The ``info`` block LeRobot keeps per video feature in meta/info.json."""
    with av.open(str(path)) as container:
        s = container.streams.video[0]
        return {
            "video.height": s.height,
            "video.width": s.width,
            "video.codec": s.codec_context.codec.canonical_name
            if hasattr(s, "codec_context")
            else s.codec.canonical_name,
            "video.pix_fmt": s.pix_fmt,
            "video.is_depth_map": False,
            "video.channels": 3,
            "has_audio": False,
        }
