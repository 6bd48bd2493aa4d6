"""Replay a recorded episode in the browser and, with --drive, on the follower.

The page (default http://127.0.0.1:8081) shows both arms in 3D posed from the recorded
positions (the follower's ghost at the recorded action), the currents and the IGBT gate of one
joint around the current time, the camera frames, a time slider, play / pause and speed.

With --drive the recorded actions go to the follower's agent over Zenoh at the dataset's fps
(the agent's clamps, max step, engage ramp and deadman apply). Stop the coordinator first; keep
the router and the follower's agent (and on emulated rigs its emulated bus) running. A real
(non-emulated) follower is only driven with --real.

Examples:
  igbt replay --dataset data/push --episode 0
  igbt replay --dataset data/push --episode 2 --drive --speed 0.5 --router tcp/127.0.0.1:7447
"""

from __future__ import annotations

import argparse
import logging
import threading

import msgspec

from agents import cli_types, clock_sync, zenoh_options
from agents.signals import install_stop_handlers, restore_handlers
from agents.zenoh_session import open_session
from server.recording.dataset_cli import dataset_root
from server.recording.reader import open_dataset
from server.recording.replay_drive import DriveOptions, FollowerDrive
from server.recording.replay_model import describe, load_episode
from server.recording.replay_ui import ReplayApp, ReplayOptions

logger = logging.getLogger(__name__)


class ReplayConfig(msgspec.Struct, frozen=True, kw_only=True):
    dataset: str
    episode: int = 0
    config: str | None = None
    """The rig config; default: the one the dataset's meta/igbt.json names."""
    host: str = "127.0.0.1"
    port: int = 8081
    ui: bool = True
    drive: bool = False
    real: bool = False
    speed: float = 1.0
    zenoh: zenoh_options.ZenohFlags = zenoh_options.ZenohFlags()
    """For --drive: endpoints added to the rig's [zenoh] table, a config file (TLS), overrides."""
    keep_open: bool = True
    """After a drive, keep the page up until Ctrl+C."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", required=True, metavar="PATH", type=dataset_root, help="the dataset's folder")
    p.add_argument(
        "--episode", type=cli_types.non_negative_int, default=0, metavar="N", help="episode index (default 0)"
    )
    p.add_argument(
        "--config",
        metavar="RIG.toml",
        type=cli_types.rig_config,
        help="rig config (default: the one the dataset was recorded with)",
    )
    p.add_argument("--host", default="127.0.0.1", help="address the page listens on (default 127.0.0.1)")
    p.add_argument("--port", type=cli_types.port, default=8081, help="port of the page (default 8081)")
    p.add_argument("--no-ui", action="store_true", help="no page (with --drive: drive only)")
    p.add_argument("--drive", action="store_true", help="drive the follower along the recorded actions")
    p.add_argument("--real", action="store_true", help="allow --drive on a real (non-emulated) follower")
    p.add_argument("--speed", type=cli_types.float_range(0.01, 100.0), default=1.0, help="playback speed (default 1.0)")
    zenoh_options.add_arguments(
        p,
        listen=False,
        connect_help="Zenoh endpoint for --drive, e.g. tcp/127.0.0.1:7447 (default: the rig's [zenoh])",
        config_help="a Zenoh JSON5 config file for --drive (TLS, ACL)",
    )
    p.add_argument(
        "--router",
        action="append",
        dest="connect",
        metavar="ENDPOINT",
        type=cli_types.zenoh_endpoint,
        help="the same as --connect (the name of earlier versions)",
    )


def run(args: argparse.Namespace) -> int:
    return main(
        ReplayConfig(
            dataset=args.dataset,
            episode=args.episode,
            config=args.config,
            host=args.host,
            port=args.port,
            ui=not args.no_ui,
            drive=args.drive,
            real=args.real,
            speed=args.speed,
            keep_open=not args.no_ui,
            zenoh=zenoh_options.from_args(args),
        )
    )


def main(cfg: ReplayConfig, stop: threading.Event | None = None) -> int:
    stop = stop or threading.Event()
    dataset = open_dataset(cfg.dataset)
    model, cameras = load_episode(dataset, cfg.episode, cfg.config)
    d = describe(model)
    logger.info(
        "%s episode %s: %r, %s frames at %s fps (%s s), mode %s, success %s, rig %s",
        cfg.dataset,
        d["episode"],
        d["task"],
        d["frames"],
        d["fps"],
        d["duration_s"],
        d["mode"],
        d["success"],
        d["rig"],
    )
    if not cfg.ui and not cfg.drive:
        logger.info("nothing to do: --no-ui without --drive")
        return 0
    previous = install_stop_handlers(stop)
    session = drive = app = clock = None
    try:
        if cfg.drive:
            session = open_session(zenoh_options.session_config(model.rig.zenoh, cfg.zenoh))
            # It drives only while no coordinator is alive: its clock is the rig's meanwhile.
            clock = clock_sync.ClockServer(session, model.rig.name)
            drive = FollowerDrive(model, session, DriveOptions(speed=cfg.speed, real=cfg.real))
            for note in drive.preflight():
                logger.info("%s", note)
        if cfg.ui:
            for cam in cameras:
                cam.start()
            app = ReplayApp(
                model,
                cameras,
                ReplayOptions(host=cfg.host, port=cfg.port, speed=cfg.speed),
                clock=(lambda: drive.t_s) if drive is not None else None,
            )
            print(f"[replay] page at {app.url}", flush=True)  # what the user opens: on stdout
        if drive is not None:
            logger.info("driving %s at %gx; Ctrl+C stops (the agents then hold)", ", ".join(drive.followers), cfg.speed)
            res = drive.run(stop)
            if app is not None:
                app.release_clock()
            for note in res.notes:
                logger.info("%s", note)
            end = f"stopped early: {res.stopped_early}" if res.stopped_early else "episode done"
            logger.info(
                "drive %s: %d frames in %.1f s; the followers hold where they are (deadman)",
                end,
                res.frames,
                res.duration_s,
            )
            if res.stopped_early and res.stopped_early != "stopped" and (app is None or not cfg.keep_open):
                return 1
        if app is not None and cfg.keep_open and not stop.is_set():
            logger.info("Ctrl+C quits")
            stop.wait()
        return 0
    finally:
        if app is not None:
            app.close()
        if drive is not None:
            drive.close()
        if clock is not None:
            clock.close()
        if session is not None:
            session.close()
        restore_handlers(previous)
