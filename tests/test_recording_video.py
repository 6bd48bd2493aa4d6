"""The staged video files (server/recording/video.py): frame i presents at exactly i / fps with
every encoder this PyAV has (LeRobot asks its decoder for frame i at that time), and a file cut
off mid-episode, as a SIGKILL leaves it, still decodes up to its last fragment."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from server.recording.recover import readable_frames
from server.recording.video import (
    CODEC_PREFERENCE,
    VideoEncoder,
    pick_codec,
    read_frames,
)

CODECS = [c for c in CODEC_PREFERENCE if pick_codec(c) == c]


@pytest.mark.parametrize("codec", CODECS)
def test_frame_i_presents_at_i_over_fps(tmp_path: Path, codec: str) -> None:
    path = tmp_path / f"{codec}.mp4"
    enc = VideoEncoder(path, 50, 64, 48, codec)
    for i in range(12):
        img = np.zeros((48, 64, 3), np.uint8)
        img[..., 1] = 20 * i
        enc.put(img)
    assert enc.finish() == 12
    frames = list(read_frames(path))
    assert [round(t * 50, 6) for t, _ in frames] == list(range(12))
    levels = [float(img[..., 1].mean()) for _, img in frames]
    assert levels[-1] > levels[0] + 150  # the frames in their order


def test_a_file_cut_off_by_a_kill_decodes_up_to_its_last_fragment(tmp_path: Path) -> None:
    path = tmp_path / "killed.mp4"
    script = textwrap.dedent(f"""
        import os, sys, time
        sys.path.insert(0, {str(Path(__file__).resolve().parents[1])!r})
        import numpy as np
        from pathlib import Path
        from server.recording.video import VideoEncoder
        enc = VideoEncoder(Path({str(path)!r}), 50, 64, 48, {CODECS[0]!r})
        for i in range(100):
            enc.put(np.full((48, 64, 3), i, np.uint8))
            time.sleep(0.005)
        time.sleep(0.5)
        os._exit(0)   # no finish(): what a SIGKILL leaves
    """)
    subprocess.run([sys.executable, "-c", script], check=True, timeout=60, env={**os.environ})
    n = readable_frames(path)
    assert 50 <= n <= 100, f"{n} frames readable of the 100 encoded"
    assert readable_frames(tmp_path / "missing.mp4") == 0


def test_the_configs_codec_names_pick_the_encoders_we_tune(tmp_path: Path) -> None:
    """[recording] codec = "h264" must reach libx264 with our options (crf, preset, no B-frames)."""
    from recording_synth import features

    from server.recording.dataset import DatasetWriter

    with DatasetWriter.create(tmp_path / "d", repo_id="local/t", fps=50, features=features(True), codec="h264") as w:
        assert w.codec == "libx264"
