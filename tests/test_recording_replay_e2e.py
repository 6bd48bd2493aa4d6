"""End to end: `igbt record` of a teleoperated episode on the emulated XM430 pair, then the
coordinator stopped and `igbt replay --drive`: the follower retraces the recorded path.

Its own module so that no other rig of tests/test_recording_replay_drive.py runs beside it on the
2-core machine (the emulated buses then keep real time)."""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from rig_runner import RigRun, free_tcp_port

from agents import messages as wire
from agents.zenoh_session import ZenohConfig, open_session
from server.recording.dataset import open_dataset
from server.recording.replay_drive import DriveOptions, FollowerDrive
from server.recording.replay_model import load_episode

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "configs" / "xm430_pair.toml"

pytestmark = [pytest.mark.slow, pytest.mark.system]  # one rerun (tests/conftest.py)


def _recording_config(tmp: Path) -> Path:
    """xm430_pair with a tiny synthetic camera and the generous deadmen a loaded 2-core machine needs."""
    import msgspec

    raw = msgspec.toml.decode(CONFIG.read_bytes())
    raw["cameras"] = {"scene": {"kind": "synthetic", "width_px": 64, "height_px": 48, "fps": 25.0}}
    raw.setdefault("coordinator", {})["stale_ms"] = 300.0
    for arm in raw["arms"].values():
        arm["deadman_ms"] = 300.0
    path = tmp / "xm430_pair.toml"
    path.write_bytes(msgspec.toml.encode(raw))
    (tmp / "urdf").symlink_to(CONFIG.parent / "urdf")
    return path


def test_an_episode_recorded_by_igbt_record_replays_on_the_emulator_along_the_recorded_path(tmp_path) -> None:
    """Teleoperate (a scripted push on the leader) and record 4 s with `igbt record`; stop the coordinator;
    `replay --drive`: the emulated follower's world retraces the recorded ``observation.state``."""
    config = _recording_config(tmp_path)
    root = tmp_path / "ds"
    with RigRun(config, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True) as run:
        stop = threading.Event()

        def operator():  # a slow push back and forth on the leader (period 2 s)
            t0 = time.monotonic()
            while not stop.is_set():
                run.observer.push("leader", [0.12 * math.sin(math.pi * (time.monotonic() - t0))])
                time.sleep(0.02)

        t = threading.Thread(target=operator, daemon=True)
        t.start()
        try:
            proc = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "server.cli",
                    "record",
                    "--config",
                    str(config),
                    "--dataset",
                    str(root),
                    "--task",
                    "push the link",
                    "--no-keyboard",
                    "--connect",
                    run.endpoint,
                    "--episodes",
                    "1",
                    "--episode-time",
                    "4",
                    "--reset-time",
                    "0",
                ],
                check=False,
                capture_output=True,
                text=True,
                timeout=90,
                cwd=ROOT,
            )
        finally:
            stop.set()
            t.join(2)
        assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
        run.observer.push("leader", [0.0])
        run.child("coordinator").stop()
        time.sleep(1.2)
        model, _ = load_episode(open_dataset(root), 0)
        recorded = model.data["observation.state"][:, 0]
        assert np.ptp(recorded) > 0.1, f"the recorded follower hardly moved ({np.ptp(recorded):.3f} rad)"
        session = open_session(ZenohConfig(mode="client", connect=(run.endpoint,)))
        worlds: list[tuple[int, float]] = []
        dec = wire.WireDecoder(wire.SimWorldState)

        def on_world(s: zenoh.Sample) -> None:
            m = dec.try_decode(s.payload.to_bytes())
            assert m is not None, "an undecodable world sample"
            worlds.append((m.stamp_ns, m.q_rad[0]))

        sub = session.declare_subscriber(wire.key(model.rig.name, "follower", "sim", "world"), on_world)
        drive = FollowerDrive(model, session, DriveOptions())
        try:
            drive.preflight()
            res = drive.run()
        finally:
            sub.undeclare()
            drive.close()
            session.close()
    assert res.stopped_early == "", res
    sent_ns = np.array([s for s, _ in res.sent], dtype=float)
    sent_t = np.array([i for _, i in res.sent], dtype=float) / model.fps
    w = np.array(worlds)
    inside = (w[:, 0] > sent_ns[0] + 0.3e9) & (w[:, 0] < sent_ns[-1])
    err = w[inside, 1] - np.interp(np.interp(w[inside, 0], sent_ns, sent_t), model.t_s, recorded)
    rms = float(np.sqrt(np.mean(err**2)))
    print(
        f"record -> replay: recorded path spans {np.ptp(recorded):.3f} rad; replay RMS {rms:.4f} rad, "
        f"max {np.abs(err).max():.4f} rad over {inside.sum()} samples; ramp {res.ramp_s:.2f} s, holds {res.holds}"
    )
    assert rms < 0.05, f"the replay did not retrace the recorded follower path: RMS {rms:.3f} rad"
