"""An episode is as long as what a decoder reads from its committed video, whatever a kill left.

The bug these pin (CHANGELOG, Fixed): a committed video was the staged *fragmented* MP4, whose
header counts no frames, so LeRobot's torchcodec (seek_mode "approximate") took
``int(fps * duration)`` frames: 57 for 58 frames at 50 fps (1.16 * 50 = 57.999...), and the
data's last row had no frame ("Invalid frame index=57 ... must be less than 57"). A recovered
episode was also encoded a second time, and the second lossy pass moved its frames' levels
by up to ~4.6/255 (read as "a frame shifted by one"). A kill under load lands on whatever
length, which is why the SIGKILL tests failed only sometimes.

Here the crash is made on disk, deterministically: the numeric records of a staged episode and
its fragmented video cut at a fragment boundary, plus half of the next fragment (a torn end).
"""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
import recording_synth as synth

from server.recording import staging
from server.recording.dataset import DatasetWriter, open_dataset
from server.recording.recover import readable_frames
from server.recording.video import GOP, VideoEncoder, header_frames, pick_codec, read_frames

CAM_FILE = f"{synth.CAM}.mp4"


def dataset_with_two_episodes(root: Path, frames_each: int = 10) -> None:
    with DatasetWriter.create(root, repo_id="local/test", fps=synth.FPS, features=synth.features(True)) as w:
        for e in range(2):
            synth.record(w, e, frames_each)


def fragment_offsets(path: Path) -> list[int]:
    """Byte offset of every top-level ``moof`` box (one fragment per keyframe, GOP frames each)."""
    data, offsets, at = path.read_bytes(), [], 0
    while at + 8 <= len(data):
        size, kind = struct.unpack_from(">I4s", data, at)
        if kind == b"moof":
            offsets.append(at)
        at += size
    return offsets


def stage_crashed_episode(root: Path, records: int, video_frames: int) -> Path:
    """What a SIGKILL leaves in ROOT/.partial: ``records`` numeric records of episode 2 and a
    fragmented video whose first ``video_frames`` frames are whole, then a torn fragment.
    Returns a copy of that video as the encoder finished it, before the cut."""
    assert video_frames % GOP == 0, "the cut falls between fragments"
    features = synth.features(True)
    header = {
        "episode_index": 2,
        "task": "interrupted",
        "metadata": {},
        "started_at": "2025-01-01T00:00:00+00:00",
        "layout": staging.layout(features),
    }
    stage = staging.Stage(root, header)
    for i in range(records):
        stage.append(i, i / synth.FPS, synth.numeric(2, i))
    stage.close()
    video = stage.dir / CAM_FILE
    encoder = VideoEncoder(video, synth.FPS, synth.W, synth.H, pick_codec())
    for i in range(video_frames + 2 * GOP):
        encoder.put(synth.image(2, i))
    encoder.finish()
    whole = shutil.copy(video, root.parent / "whole.mp4")
    offsets = fragment_offsets(video)
    cut_byte, next_byte = offsets[video_frames // GOP], offsets[video_frames // GOP + 1]
    data = video.read_bytes()
    video.write_bytes(data[: cut_byte + (next_byte - cut_byte) // 2])
    assert readable_frames(video) == video_frames
    return Path(whole)


@pytest.mark.parametrize(
    ("records", "video_frames"),
    [
        (70, 58),  # records ahead of the video (frames in the encoder's queue): 58 is int(50 * 1.16) = 57
        (57, 60),  # records behind it: the cut falls inside a fragment
        (140, 116),  # 116 too is one short in floating point (2.32 * 50)
    ],
)
def test_recovered_length_is_the_frames_the_committed_video_holds(
    tmp_path: Path, records: int, video_frames: int
) -> None:
    root = tmp_path / "ds"
    dataset_with_two_episodes(root)
    whole = stage_crashed_episode(root, records, video_frames)

    with DatasetWriter.open(root, fps=synth.FPS, features=synth.features(True)) as w:
        assert w.recovered.startswith("recovered the interrupted episode 2 ("), w.recovered
    ds = open_dataset(root)
    length = ds.episodes[2]["length"]
    assert length == min(records, video_frames)
    video = ds.video_path(2, synth.CAM)
    # Every data row has its frame, as a decoder reads it and as the header (torchcodec) states it.
    assert len(ds.frames(2)["timestamp"]) == length == readable_frames(video) == header_frames(video)
    assert ds.num_frames == 20 + length
    # The frames are the staged ones, bit for bit (a packet copy, no second lossy encode).
    recovered = [img for _, img in read_frames(video)]
    staged = [img for _, img in read_frames(whole)][:length]
    assert all(np.array_equal(a, b) for a, b in zip(recovered, staged, strict=True))
    times_s = [t for t, _ in ds.video_frames(2, synth.CAM)]
    np.testing.assert_allclose(times_s, np.arange(length) / synth.FPS, atol=1e-6)
    expect = np.stack([synth.numeric(2, i)["observation.state"] for i in range(length)])
    np.testing.assert_array_equal(ds.frames(2)["observation.state"], expect)


@pytest.mark.parametrize("frames", [29, 57, 58])
def test_a_committed_video_header_counts_its_frames(tmp_path: Path, frames: int) -> None:
    """Not only recovered episodes: a recorded episode of 58 frames lost its last frame in LeRobot too."""
    root = tmp_path / "ds"
    with DatasetWriter.create(root, repo_id="local/test", fps=synth.FPS, features=synth.features(True)) as w:
        synth.record(w, 0, frames)
    video = open_dataset(root).video_path(0, synth.CAM)
    assert header_frames(video) == readable_frames(video) == frames


@pytest.mark.slow
def test_lerobot_reads_the_last_frame_of_every_episode(tmp_path: Path) -> None:
    from test_recording_lerobot import lerobot_load

    root = tmp_path / "ds"
    with DatasetWriter.create(root, repo_id="local/test", fps=synth.FPS, features=synth.features(True)) as w:
        for e, frames in enumerate((29, 57)):
            synth.record(w, e, frames)
    stage_crashed_episode(root, records=70, video_frames=58)
    with DatasetWriter.open(root, fps=synth.FPS, features=synth.features(True)) as w:
        assert w.recovered.startswith("recovered the interrupted episode 2 (58 frames"), w.recovered
    last_frames = [28, 29 + 56, 29 + 57 + 57]
    out = lerobot_load(root, *last_frames)
    assert out["num_frames"] == 29 + 57 + 58
    for index, episode in zip(last_frames, range(3), strict=True):
        item = out["items"][str(index)]
        assert item["episode_index"] == episode
        assert item["shapes"][synth.CAM] == [3, synth.H, synth.W]
