"""`igbt record` on the emulated XM430 pair: real router, coordinator, agents and emulators, real
Zenoh, the recorder as a real `igbt record` process with a synthetic camera; a scripted operator
pushes the leader. The datasets it writes are checked frame by frame, loaded by LeRobot itself,
survive a SIGKILL mid-episode, and the UI's recording actions (over Zenoh) drive it."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import msgspec
import numpy as np
import pytest
from rig_runner import RigRun, free_tcp_port
from test_recording_lerobot import lerobot_load

from agents import messages as wire
from server.launcher import wait_for
from server.recording.dataset import DatasetWriter, open_dataset
from server.recording.features import rig_layout

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
FPS = 50
STARTUP_S = 90.0  # the recorder's start, under the suite's load (see StatusWatch.wait)
pytestmark = [pytest.mark.slow, pytest.mark.system]


def _config(tmp: Path) -> Path:
    raw = msgspec.toml.decode((CONFIGS / "xm430_pair.toml").read_bytes())
    raw["cameras"] = {"scene": {"kind": "synthetic", "width_px": 64, "height_px": 48, "fps": 25.0}}
    raw.setdefault("coordinator", {})["stale_ms"] = 300.0  # a loaded 2-core test machine
    for arm in raw["arms"].values():
        arm["deadman_ms"] = 300.0
    path = tmp / "xm430_pair.toml"
    path.write_bytes(msgspec.toml.encode(raw))
    (tmp / "urdf").symlink_to(CONFIGS / "urdf")
    return path


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec")
    with RigRun(_config(tmp), f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True) as run:
        stop = threading.Event()

        def operator():  # a slow push back and forth on the leader (period 2 s)
            t0 = time.monotonic()
            while not stop.is_set():
                run.observer.push("leader", [0.10 * math.sin(math.pi * (time.monotonic() - t0))])
                time.sleep(0.02)

        t = threading.Thread(target=operator, daemon=True)
        t.start()
        yield run
        stop.set()
        t.join(2)


def _record(run: RigRun, dataset: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "server.cli",
            "record",
            "--config",
            run.config_path,
            "--dataset",
            str(dataset),
            "--task",
            "push the link",
            "--no-keyboard",
            "--connect",
            run.endpoint,
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


class StatusWatch:
    """The recorder's RecorderStatus messages, newest kept."""

    def __init__(self, run: RigRun) -> None:
        self.latest: wire.RecorderStatus | None = None
        dec = wire.WireDecoder(wire.RecorderStatus)

        def on(s):
            m = dec.try_decode(s.payload.to_bytes())
            if m is not None:
                self.latest = m

        self.sub = run.observer.session.declare_subscriber(wire.key(run.rig.name, "recorder", "status"), on)
        self.run, self.seq = run, 0
        self.proc: subprocess.Popen | None = None

    def act(self, action: wire.RecorderAction, notes: str = "") -> None:
        self.seq += 1
        self.run.observer.session.put(
            wire.key(self.run.rig.name, "recorder", "control"),
            wire.encode(wire.RecorderControl(seq=self.seq, stamp_ns=time.time_ns(), action=action, notes=notes)),
        )

    def wait(self, pred, timeout_s: float = 20.0) -> wire.RecorderStatus:
        """Wait for a status matching ``pred``.

        The clock starts at the recorder's first status: its start (imports, session, dataset,
        cameras) took more than 20 s under the suite's load on this 2-core machine, and that is
        not what a step of a test measures. A recorder that exited fails the wait at once, with
        its output.
        """
        started = wait_for(lambda: self.latest is not None or self._exited(), STARTUP_S)
        assert started and self.latest is not None, self._why("never published a status")
        assert wait_for(lambda: pred(self.latest) or self._exited(), timeout_s) and pred(self.latest), self._why(
            f"status never matched: {self.latest}"
        )
        return self.latest

    def _exited(self) -> bool:
        return self.proc is not None and self.proc.poll() is not None

    def _why(self, what: str) -> str:
        if not self._exited():
            return f"recorder {what}"
        assert self.proc is not None and self.proc.stdout is not None
        return f"recorder {what}; it exited with {self.proc.returncode}:\n{self.proc.stdout.read()}"

    def close(self) -> None:
        self.sub.undeclare()


@contextmanager
def recording(rig: RigRun, root: Path, *extra: str):
    """`igbt record` with a StatusWatch on it; both cleaned up whatever the test does."""
    watch = StatusWatch(rig)
    proc = watch.proc = _record(rig, root, *extra)
    try:
        yield proc, watch
    finally:
        watch.close()
        if proc.poll() is None:
            proc.kill()


def test_recorded_episodes_hold_the_frames_timestamps_names_and_statistics(rig, tmp_path):
    root = tmp_path / "ds"
    proc = _record(rig, root, "--episodes", "2", "--episode-time", "2", "--reset-time", "0.5")
    out, _ = proc.communicate(timeout=90)
    assert proc.returncode == 0, out
    ds = open_dataset(root)
    assert ds.num_episodes == 2 and ds.fps == FPS
    layout = rig_layout(rig.rig)
    assert set(ds.features) == set(layout.features)
    assert ds.features["observation.state"].names == rig.rig.arm("follower").joint_names
    for ep in range(2):
        fr = ds.frames(ep)
        n = len(fr["timestamp"])
        fr = {k: (v.reshape(n, -1) if k in layout.features else v) for k, v in fr.items()}
        assert 95 <= n <= 115, f"episode {ep}: {n} frames for 2 s at {FPS} fps"
        np.testing.assert_allclose(fr["timestamp"], np.arange(n) / FPS, atol=1e-6)
        assert fr["frame_index"].tolist() == list(range(n))
        for key, f in layout.features.items():
            if not f.is_video:
                assert fr[key].shape == (n, f.shape[0]), key
        leader, action = fr["observation.leader.state"][:, 0], fr["action"][:, 0]
        assert np.ptp(leader) > 0.05, "the pushed leader did not move in the recording"
        # The follower's commanded position is the leader's (beta = 1), a tick or two behind.
        assert np.median(np.abs(action - leader)) < 0.05
        assert np.all(fr["observation.mode"][:, 0] == 2)  # IGBT
        assert np.all(np.isfinite(fr["observation.gate"]))
        frames = list(ds.video_frames(ep, "observation.images.scene"))
        assert len(frames) == n and frames[0][1].shape == (48, 64, 3)
    stats = json.loads((root / "meta" / "stats.json").read_text())
    allq = np.concatenate([ds.frames(e)["observation.state"].reshape(-1, 1) for e in range(2)])
    np.testing.assert_allclose(stats["observation.state"]["mean"], allq.mean(axis=0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(stats["observation.state"]["max"], allq.max(axis=0), rtol=1e-5, atol=1e-6)
    meta = ds.episodes[0]
    assert meta["length"] == len(ds.frames(0)["timestamp"])
    seen = lerobot_load(root)
    assert seen["num_episodes"] == 2 and seen["num_frames"] == ds.num_frames


def test_a_sigkill_mid_episode_leaves_every_finished_episode_loadable(rig, tmp_path):
    root = tmp_path / "ds"
    with recording(rig, root, "--episode-time", "1.5", "--reset-time", "0.3") as (proc, watch):
        watch.wait(lambda s: s.episodes_saved >= 1 and s.phase == "recording" and s.frames > 20, 60)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    saved = open_dataset(root).num_episodes
    assert saved >= 1
    with DatasetWriter.open(root, fps=FPS, features=rig_layout(rig.rig).features) as w:
        # The interrupted episode comes back as a failed one (or is dropped if it had no frame).
        recovered = w.recovered.startswith("recovered")
        assert recovered or w.recovered.startswith("discarded"), w.recovered
        assert w.num_episodes == saved + recovered
    ds = open_dataset(root)
    if recovered:
        last = ds.episodes[saved]
        assert last["recovered"] is True and last["success"] is False
        assert len(list(ds.video_frames(saved, "observation.images.scene"))) == last["length"]
    assert lerobot_load(root)["num_episodes"] == saved + recovered


def test_the_uis_actions_record_mark_failed_discard_and_quit(rig, tmp_path):
    root = tmp_path / "ds"
    # Success here is the operator's mark alone: a stale frame or two of a short episode on a loaded
    # machine must not flag it (the recorder's own verdict: tests/test_recording_recorder.py).
    flags = ("--start-idle", "--episode-time", "0", "--reset-time", "30", "--max-stale-fraction", "1")
    with recording(rig, root, *flags) as (proc, watch):
        watch.wait(lambda s: s.phase == "idle")
        watch.act("record")
        watch.wait(lambda s: s.phase == "recording" and s.frames > 10)
        watch.act("mark_failed", notes="slipped")
        watch.wait(lambda s: not s.success)
        watch.act("next")
        watch.wait(lambda s: s.episodes_saved == 1 and s.phase == "resetting")
        watch.act("record")  # cut the reset short
        watch.wait(lambda s: s.phase == "recording" and s.frames > 5)
        watch.act("discard")
        watch.wait(lambda s: s.phase == "resetting" and "discarded" in s.message)
        watch.act("record")
        watch.wait(lambda s: s.phase == "recording" and s.frames > 5)
        watch.act("quit")
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
    ds = open_dataset(root)
    assert ds.num_episodes == 2
    eps = ds.episodes
    assert [bool(e["success"]) for e in eps] == [False, True], eps
    assert "slipped" in eps[0]["notes"]
    assert eps[0]["metadata"]["mode"] == "igbt" and eps[0]["metadata"]["fps"] == FPS


def test_appending_with_other_features_is_refused_naming_them(rig, tmp_path):
    root = tmp_path / "ds"
    layout = rig_layout(rig.rig)
    other = {k: v for k, v in layout.features.items() if k != "observation.images.scene"}
    DatasetWriter.create(root, repo_id="local/x", fps=FPS, features=other).close()
    proc = _record(rig, root, "--episodes", "1", "--episode-time", "1")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "observation.images.scene" in out and "cannot append" in out, out


def test_14_recording_through_a_killed_and_restarted_follower_agent_loses_no_finished_episode(rig, tmp_path):
    from reliability import record

    root = tmp_path / "ds"
    with recording(rig, root, "--episode-time", "1.5", "--reset-time", "0.3") as (proc, watch):
        watch.wait(lambda s: s.episodes_saved >= 1 and s.phase == "recording" and s.frames > 10, 60)
        follower = [c for _, c in rig.launcher.children if c.name == "follower"][-1]
        follower.proc.send_signal(signal.SIGKILL)
        st = watch.wait(lambda s: s.episodes_saved >= 2, 30)
        rig.start_agent("follower")
        watch.wait(lambda s: s.episodes_saved >= 4, 60)
        watch.act("quit")
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
    ds = open_dataset(root)
    assert ds.num_episodes >= 4
    notes = [e["notes"] for e in ds.episodes]
    assert any("stale" in n for n in notes), notes
    assert lerobot_load(root)["num_episodes"] == ds.num_episodes
    # A readiness wait: the restarted agent's first contact with its bus retries with backoff, and
    # under the suite's load it held more than 20 s (a fresh-clone run of session 8).
    obs = rig.observer
    assert wait_for(lambda: obs.states["follower"].holding is False, 60), obs.states["follower"].hold_reason
    record(
        14,
        "recording while the follower agent is SIGKILLed and restarted",
        "finished episodes never lost; frames while an arm is silent are counted stale in the episode",
        f"{ds.num_episodes} episodes saved and loadable by LeRobot; {sum('stale' in n for n in notes)} "
        "marked with stale frames",
        True,
        episodes=ds.num_episodes,
    )
    assert st is not None
