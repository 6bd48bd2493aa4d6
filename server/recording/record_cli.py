"""Record teleoperation demonstrations of a running rig into a LeRobot v3.0 dataset.

The rig (agents, coordinator, router) runs as usual, e.g. `igbt demo --rig koch`; this
process listens to it over Zenoh and records episodes: follower and leader positions and
currents, the IGBT gate and gravity feedforward, the mode, the action (the follower's
commanded positions), and the rig's cameras. An existing dataset at --dataset is appended
to (its features must match). Control it with the keys below or the UI's recording panel.

Example:  igbt record --config configs/koch.toml --dataset data/koch_push --task "push the block" --episodes 5
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
from pathlib import Path

import msgspec

from agents import cli_types, clock_sync, zenoh_options
from agents.config import load_rig
from agents.errors import IgbtError
from agents.messages import RecorderStatus
from agents.signals import install_stop_handlers, restore_handlers
from agents.zenoh_session import open_session
from server.recording.cameras import open_cameras
from server.recording.dataset import DatasetWriter
from server.recording.features import NUMERIC_UNITS, rig_layout
from server.recording.keys import HELP, KeyReader
from server.recording.quality import DEFAULT_MAX_STALE_FRACTION
from server.recording.recorder import Recorder, SessionPlan


class RecordOptions(msgspec.Struct, frozen=True, kw_only=True):
    config: str
    dataset: str
    task: str
    episodes: int = 0
    episode_time_s: float | None = None
    reset_time_s: float | None = None
    fps: int | None = None
    repo_id: str | None = None
    start_idle: bool = False
    notes: str = ""
    keyboard: bool = True
    force_action: bool | None = None
    max_stale_fraction: float = DEFAULT_MAX_STALE_FRACTION
    zenoh: zenoh_options.ZenohFlags = zenoh_options.ZenohFlags()


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        required=True,
        type=cli_types.rig_config,
        help="rig config file, or a shipped rig's name (e.g. koch)",
    )
    p.add_argument(
        "--dataset", required=True, type=cli_types.folder_path, help="dataset folder (created, or appended to)"
    )
    p.add_argument("--task", required=True, help='what the operator does, e.g. "push the block"')
    p.add_argument(
        "--episodes", type=cli_types.non_negative_int, default=0, help="episodes to record (default 0: until quit)"
    )
    p.add_argument(
        "--episode-time",
        type=cli_types.non_negative_float,
        dest="episode_time_s",
        help="seconds per episode (default: [recording] episode_time_s; 0: until 'next')",
    )
    p.add_argument(
        "--reset-time",
        type=cli_types.non_negative_float,
        dest="reset_time_s",
        help="seconds between episodes to reset the scene (default: [recording] reset_time_s)",
    )
    p.add_argument("--fps", type=cli_types.int_range(1, 1000), help="dataset frame rate (default: [recording] fps)")
    p.add_argument("--repo-id", help="LeRobot repo id stored in the dataset (default local/<folder name>)")
    p.add_argument("--start-idle", action="store_true", help="wait for Record (UI) or space before the first episode")
    p.add_argument("--notes", default="", help="operator notes stored with every episode")
    p.add_argument("--no-keyboard", dest="keyboard", action="store_false", help="ignore the terminal's keys")
    p.add_argument(
        "--force-action",
        dest="force_action",
        action="store_true",
        default=None,
        help="also record the leader's currents as action.effort",
    )
    p.add_argument(
        "--max-stale-fraction",
        type=cli_types.float_range(0.0, 1.0),
        default=DEFAULT_MAX_STALE_FRACTION,
        help="an episode with a larger share of frames sampled from stale states (or any frame during a "
        f"fault) is saved with success = false (0..1, default {DEFAULT_MAX_STALE_FRACTION:g})",
    )
    zenoh_options.add_arguments(p)


def run(args: argparse.Namespace) -> int:
    return main(
        RecordOptions(
            config=args.config,
            dataset=args.dataset,
            task=args.task,
            episodes=args.episodes,
            episode_time_s=args.episode_time_s,
            reset_time_s=args.reset_time_s,
            fps=args.fps,
            repo_id=args.repo_id,
            start_idle=args.start_idle,
            notes=args.notes,
            keyboard=args.keyboard,
            force_action=args.force_action,
            max_stale_fraction=args.max_stale_fraction,
            zenoh=zenoh_options.from_args(args),
        )
    )


def progress_line(st: RecorderStatus, width: int = 24) -> str:
    """One terminal line: phase, episode counter, elapsed time with a bar, frames."""
    target = f"/{st.episodes_target}" if st.episodes_target else ""
    head = f"{st.phase.upper():9s} episode {st.episode_index} (saved {st.episodes_saved}{target})"
    if st.phase_time_s > 0:
        frac = min(1.0, st.elapsed_s / st.phase_time_s)
        bar = "#" * round(frac * width)
        head += f" [{bar:<{width}}] {st.elapsed_s:5.1f}/{st.phase_time_s:.0f} s"
    else:
        head += f" {st.elapsed_s:6.1f} s"
    if st.phase == "recording":
        head += (
            f" {st.frames} frames"
            + ("" if st.success else " FAILED")
            + (f" ({st.stale_frames} stale)" if st.stale_frames else "")
            + (f" ({st.fault_frames} faulted)" if st.fault_frames else "")
            + (f" NOT SUCCESS: {st.quality}" if st.quality else "")
        )
    return head


class _Terminal:
    """Progress on one rewritten line when stdout is a terminal; events as lines otherwise."""

    def __init__(self) -> None:
        self.tty = sys.stdout.isatty()
        self.last_message = ""

    def __call__(self, st: RecorderStatus) -> None:
        if st.message and st.message != self.last_message:
            self.last_message = st.message
            print(("\r\033[K" if self.tty else "") + f"[record] {st.message}", flush=True)
        if self.tty:
            print("\r\033[K" + progress_line(st), end="", flush=True)


def main(opts: RecordOptions, stop: threading.Event | None = None) -> int:
    rig = load_rig(opts.config)
    rec = rig.recording
    fps = opts.fps or int(rec.fps)
    if fps != rec.fps and opts.fps is None:
        raise IgbtError(f"{rig.path}: recording.fps = {rec.fps} must be a whole number (LeRobot needs one)")
    layout = rig_layout(rig, force_action=opts.force_action)
    episode_s = rec.episode_time_s if opts.episode_time_s is None else opts.episode_time_s
    plan = SessionPlan(
        task=opts.task,
        episodes=opts.episodes,
        episode_time_s=episode_s,
        reset_time_s=rec.reset_time_s if opts.reset_time_s is None else opts.reset_time_s,
        start_idle=opts.start_idle,
        notes=opts.notes,
        max_stale_fraction=opts.max_stale_fraction,
    )
    root = Path(opts.dataset)
    if rec.nice > 0:
        try:
            os.nice(rec.nice)  # frames are stamped on the grid; a late sampler fills, never skips
        except OSError:
            pass
    writer = DatasetWriter.open_or_create(
        root,
        repo_id=opts.repo_id or f"local/{root.resolve().name}",
        fps=fps,
        features=layout.features,
        robot_type=rig.name,
        expected_episode_s=episode_s or 120.0,
        codec=rec.codec,
        metadata={
            "rig": rig.name,
            "config": rig.path,
            "units": NUMERIC_UNITS,
            "pairs": [
                {"pair": p.pair, "leader": p.leader, "follower": p.follower, "start": p.start, "stop": p.stop}
                for p in layout.pairs
            ],
        },
    )
    stop = stop or threading.Event()
    previous = install_stop_handlers(stop)
    session = keys = clock = None
    try:
        session = open_session(zenoh_options.session_config(rig.zenoh, opts.zenoh))
        clock = clock_sync.start_client(session, rig.name)  # rig time from the coordinator's clock
        recorder = Recorder(rig, session, writer, layout, open_cameras(rig), plan, fps=fps, on_status=_Terminal())
        print(
            f"[record] {root}: {writer.num_episodes} episodes so far; task {opts.task!r}; {fps} fps; "
            f"features {', '.join(layout.features)}",
            flush=True,
        )
        if opts.keyboard:
            keys = KeyReader(recorder.actions.put).start()
            if keys.active:
                print(f"[record] {HELP}", flush=True)
        code = recorder.run(stop)
        print(
            f"\n[record] {len(recorder.saved)} episodes saved this session "
            f"({writer.num_episodes} in {root}){': ' + recorder.error if recorder.error else ''}",
            flush=True,
        )
        return code
    finally:
        if keys is not None:
            keys.close()
        writer.close()
        if clock is not None:
            clock.close()
        if session is not None:
            session.close()
        restore_handlers(previous)
