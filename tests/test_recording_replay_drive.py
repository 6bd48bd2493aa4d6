"""`igbt replay --drive`: router + the follower's agent on its emulated bus + the drive of a recorded
cosine; the emulated follower's world position follows the recorded action, and the drive refuses
what it must (a real arm, a running coordinator, other commanders, no agent)."""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from replay_data import CONFIG, FPS, SINE_HZ, frame

from agents.config import load_rig
from agents.zenoh_options import ZenohFlags
from server.recording import replay_cli
from server.recording.dataset import DatasetWriter, open_dataset
from server.recording.features import rig_layout
from server.recording.replay_model import EpisodeModel

pytestmark = pytest.mark.system


# ---------------------------------------------------------------------------------- (3) drive
DRIVE_S = 6.0


def cosine_q(t):
    """Starts 0.3 rad from the follower's rest (beyond its 0.15 rad start tolerance): the agent ramps."""
    return 0.3 * np.cos(2 * np.pi * SINE_HZ * np.asarray(t))


def write_drive_dataset(root: Path, config: Path) -> Path:
    rig = load_rig(config)
    layout = rig_layout(rig, camera_shapes={})
    with DatasetWriter.create(
        root,
        repo_id="local/drive",
        fps=FPS,
        features=layout.features,
        robot_type=rig.name,
        metadata={"rig": rig.name, "config": str(config)},
    ) as w:
        w.begin_episode(task="drive the cosine", metadata={"mode": "igbt"})
        for i in range(int(DRIVE_S * FPS)):
            f = frame(layout, i, camera=False)
            f["action"][0] = cosine_q(i / FPS)
            w.add_frame(f, timestamp_s=i / FPS)
        w.end_episode(success=True)
    return root


@pytest.fixture(scope="module")
def follower_rig(tmp_path_factory):
    """Router + the follower's emulated bus + the follower's agent (processes); no coordinator.

    The emulated bus is a process of its own at the emulators' priority: as a thread inside the
    test process it shared the GIL with the drive under test, and under the suite's load it
    stopped answering long enough to fault the follower (a fresh-clone run of session 8).
    """
    from rig_runner import RigRun, free_tcp_port
    from ui_rig import lenient_config

    from server.launcher import set_priority

    folder = tmp_path_factory.mktemp("rig")
    config = lenient_config(CONFIG, folder, rate_hz=250.0)
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    run = RigRun(config, endpoint)
    try:
        run.start_router()
        link = str(folder / "follower.pty")
        run.launcher.start(
            "emulate",
            "emu-follower",
            ["emulate", "--config", str(config), "--arm", "follower", "--link", link, "--connect", endpoint],
            lambda line: line.strip() == link,
        )
        if run.emulator_priority is not None:
            set_priority(run.child("emu-follower").proc.pid, run.emulator_priority)
        run.links["follower"] = link
        run.start_agent("follower")
        yield {
            "run": run,
            "config": config,
            "endpoint": endpoint,
            "dataset": write_drive_dataset(folder / "ds", config),
        }
    finally:
        run.__exit__()


def _session(endpoint: str):
    from agents.zenoh_session import ZenohConfig, open_session

    return open_session(ZenohConfig(mode="client", connect=(endpoint,)))


@pytest.mark.slow
def test_drive_moves_the_emulated_follower_along_the_recorded_action(follower_rig) -> None:
    from agents import messages as wire
    from server.recording.replay_drive import DriveOptions, FollowerDrive

    model = EpisodeModel(open_dataset(follower_rig["dataset"]), 0, load_rig(follower_rig["config"]))
    session = _session(follower_rig["endpoint"])
    worlds: list[tuple[int, float]] = []
    dec = wire.WireDecoder(wire.SimWorldState)

    def on_world(s):
        m = dec.try_decode(s.payload.to_bytes())
        if m is not None:
            worlds.append((m.stamp_ns, m.q_rad[0]))  # the emulator's clock at its physics snapshot

    sub = session.declare_subscriber(wire.key(model.rig.name, "follower", "sim", "world"), on_world)
    drive = FollowerDrive(model, session, DriveOptions())
    try:
        notes = drive.preflight()
        assert any("emulated" in n for n in notes), notes
        assert any("ramps" in n for n in notes), notes  # 0.3 rad from the first frame
        res = drive.run()
    finally:
        sub.undeclare()
        drive.close()
        session.close()
    assert res.stopped_early == "" and res.frames >= model.n - 5, res
    assert res.ramp_s > 0.3, "the agent should have ramped to the first frame (0.3 rad away)"
    sent_ns = np.array([s for s, _ in res.sent], dtype=float)
    sent_t = np.array([i for _, i in res.sent], dtype=float) / FPS
    w = np.array(worlds)
    inside = (w[:, 0] > sent_ns[0] + 0.5e9) & (w[:, 0] < sent_ns[-1])
    assert inside.sum() > 100, f"only {inside.sum()} world samples during the episode"
    t_ep = np.interp(w[inside, 0], sent_ns, sent_t)
    err = w[inside, 1] - cosine_q(t_ep)
    rms = float(np.sqrt(np.mean(err**2)))
    print(
        f"drive tracking: RMS {rms:.4f} rad, max {np.abs(err).max():.4f} rad over {inside.sum()} samples, "
        f"ramp {res.ramp_s:.2f} s, holds {res.holds}"
    )
    assert rms < 0.05, f"the follower did not follow the recorded action: RMS {rms:.3f} rad"
    # After the drive the agent's deadman holds the follower at the last frame.
    time.sleep(0.3)
    assert abs(w[-1, 1] - cosine_q(model.duration_s)) < 0.08

    session = _session(follower_rig["endpoint"])
    try:
        got: list[wire.ArmState | None] = []
        dec_s = wire.WireDecoder(wire.ArmState)
        sub = session.declare_subscriber(
            wire.key(model.rig.name, "follower", "state"), lambda s: got.append(dec_s.try_decode(s.payload.to_bytes()))
        )
        time.sleep(0.5)
        sub.undeclare()
    finally:
        session.close()
    last = got[-1] if got else None
    assert last is not None and last.holding and "deadman" in last.hold_reason, last


def _fake_rig_model(follower_rig, name: str) -> EpisodeModel:
    import msgspec

    rig = msgspec.structs.replace(load_rig(follower_rig["config"]), name=name)
    return EpisodeModel(open_dataset(follower_rig["dataset"]), 0, rig)


def _state(seq: int, q: float) -> bytes:
    from agents import messages as wire

    return wire.encode(
        wire.ArmState(
            seq=seq,
            stamp_ns=time.time_ns(),
            arm="follower",
            q_rad=[q],
            dq_rad_s=[0.0],
            current_a=[0.0],
            hardware_error=[0],
            servo=["position"],
            torque_on=[True],
            goal_position_rad=[q],
            goal_current_a=[2.0],
            holding=True,
            hold_reason="no command received yet",
        )
    )


@pytest.mark.slow
def test_drive_refuses_a_real_arm_a_running_coordinator_and_other_commanders(follower_rig) -> None:
    """A fake follower (an ArmState publisher, no emulator behind it) on a rig of its own name."""
    from agents import messages as wire
    from server.recording.replay_drive import DriveOptions, DriveRefused, FollowerDrive

    model = _fake_rig_model(follower_rig, "fakerig")
    session = _session(follower_rig["endpoint"])
    stop = threading.Event()
    pub = session.declare_publisher(wire.key("fakerig", "follower", "state"))

    def publish_states():
        k = 0
        while not stop.wait(0.01):
            k += 1
            pub.put(_state(k, 0.3))

    t = threading.Thread(target=publish_states, daemon=True)
    t.start()
    drives = []

    def drive(**kw):
        d = FollowerDrive(model, session, DriveOptions(**kw))
        drives.append(d)
        return d

    try:
        with pytest.raises(DriveRefused, match=r"real arm.*--real"):
            drive().preflight()
        notes = drive(real=True).preflight()
        assert any("REAL" in n for n in notes), notes
        token = session.liveliness().declare_token(wire.key("fakerig", "alive", "coordinator"))
        try:
            with pytest.raises(DriveRefused, match=r"coordinator is running.*stop it first"):
                drive(real=True).preflight()
        finally:
            token.undeclare()
        time.sleep(0.2)
        cmd_pub = session.declare_publisher(wire.key("fakerig", "follower", "command"))

        def publish_commands() -> None:
            for k in range(60):
                cmd_pub.put(
                    wire.encode(
                        wire.ArmCommand(
                            seq=k + 1,
                            stamp_ns=time.time_ns(),
                            arm="follower",
                            servo="position",
                            goal_position_rad=[0.0],
                            goal_current_a=[1.0],
                        )
                    )
                )
                time.sleep(0.02)

        other = threading.Thread(target=publish_commands, daemon=True)
        other.start()
        with pytest.raises(DriveRefused, match="someone else publishes commands"):
            drive(real=True).preflight()
        other.join()
        cmd_pub.undeclare()
        with pytest.raises(DriveRefused, match="speed"):
            drive(speed=10.0)
    finally:
        stop.set()
        t.join()
        for d in drives:
            d.close()
        pub.undeclare()
        session.close()


@pytest.mark.slow
def test_drive_without_an_agent_says_to_start_it(follower_rig) -> None:
    from server.recording.replay_drive import DriveOptions, DriveRefused, FollowerDrive

    session = _session(follower_rig["endpoint"])
    d = FollowerDrive(_fake_rig_model(follower_rig, "nobody"), session, DriveOptions(state_timeout_s=1.0))
    try:
        with pytest.raises(DriveRefused, match=r"no state from follower 'follower'.*igbt agent"):
            d.preflight()
    finally:
        d.close()
        session.close()


@pytest.mark.slow
def test_after_a_replay_a_new_coordinator_counting_from_1_commands_the_follower(follower_rig) -> None:
    """The drive's sequence numbers start at the wall clock (above any coordinator's counter); the
    agent takes a lower ``seq`` again once the previous sender has been silent for a second."""
    from agents import messages as wire
    from server.recording.replay_drive import DriveOptions, FollowerDrive

    model = EpisodeModel(open_dataset(follower_rig["dataset"]), 0, load_rig(follower_rig["config"]))
    session = _session(follower_rig["endpoint"])
    got: list[wire.ArmState | None] = []
    dec = wire.WireDecoder(wire.ArmState)
    sub = session.declare_subscriber(
        wire.key(model.rig.name, "follower", "state"), lambda s: got.append(dec.try_decode(s.payload.to_bytes()))
    )
    d = FollowerDrive(model, session, DriveOptions(speed=4.0))
    try:
        d.preflight()
        assert d.run().stopped_early == ""
        time.sleep(1.3)
        pub = session.declare_publisher(wire.key(model.rig.name, "follower", "command"))
        last = got[-1]
        assert last is not None
        q = last.q_rad[0]
        for k in range(1, 60):
            pub.put(
                wire.encode(
                    wire.ArmCommand(
                        seq=k,
                        stamp_ns=time.time_ns(),
                        arm="follower",
                        servo="position",
                        goal_position_rad=[q],
                        goal_current_a=[2.0],
                    )
                )
            )
            time.sleep(0.01)
        pub.undeclare()
        applied = [s.command_seq for s in got[-30:] if s is not None]
    finally:
        sub.undeclare()
        d.close()
        session.close()
    assert max(applied) > 0 and max(applied) < 60, f"the agent ignored the new sender's commands: {applied}"


@pytest.mark.slow
def test_igbt_replay_drive_command_serves_the_page_and_drives(follower_rig, capsys, caplog) -> None:
    from rig_runner import free_tcp_port

    caplog.set_level(logging.INFO, logger="server")
    cfg = replay_cli.ReplayConfig(
        dataset=str(follower_rig["dataset"]),
        episode=0,
        port=free_tcp_port(),
        drive=True,
        speed=4.0,
        zenoh=ZenohFlags(connect=(follower_rig["endpoint"],)),
        keep_open=False,
    )
    assert replay_cli.main(cfg) == 0
    text = capsys.readouterr().out + "\n".join(r.getMessage() for r in caplog.records)
    assert "drive the cosine" in text and "page at http://127.0.0.1:" in text, text
    assert "follower: emulated" in text and "drive episode done" in text, text
