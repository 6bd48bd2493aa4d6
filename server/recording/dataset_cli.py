"""Inspect a recorded LeRobotDataset v3.0 on local disk.

Subcommands:
  info PATH    episodes, frames, fps, robot type, tasks, features (shapes, dtypes, names),
               per-episode length / success / task, total duration, video keys and codec

Examples:
  igbt dataset info ~/datasets/koch_push
  igbt dataset info ~/datasets/koch_push --json
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TextIO

import msgspec

from server.recording.reader import Dataset, open_dataset


class InfoConfig(msgspec.Struct, frozen=True, kw_only=True):
    """What `igbt dataset info` prints."""

    path: str
    as_json: bool = False


def summary(ds: Dataset) -> dict:
    """Everything `info` prints, as plain data."""
    feats = {k: {"dtype": f.dtype, "shape": list(f.shape), "names": f.names} for k, f in ds.features.items()}
    videos = {k: ds.info["features"][k].get("info", {}) for k in ds.video_keys}
    episodes = [
        {
            "episode_index": int(e["episode_index"]),
            "length": int(e["length"]),
            "duration_s": int(e["length"]) / ds.fps,
            "task": (e["tasks"] or [""])[0],
            "success": e["success"],
            "recovered": e["recovered"],
            "mode": e["metadata"].get("mode"),
            "notes": e["notes"],
        }
        for e in ds.episodes
    ]
    return {
        "path": str(ds.root),
        "codebase_version": ds.info["codebase_version"],
        "fps": ds.fps,
        "robot_type": ds.robot_type,
        "episodes": ds.num_episodes,
        "frames": ds.num_frames,
        "duration_s": ds.num_frames / ds.fps,
        "tasks": ds.tasks,
        "features": feats,
        "videos": videos,
        "metadata": ds.metadata,
        "per_episode": episodes,
    }


def print_info(s: dict, out: TextIO) -> None:
    w = out.write
    w(f"dataset {s['path']}  (LeRobot {s['codebase_version']})\n")
    w(f"  robot type  {s['robot_type']}\n  fps         {s['fps']}\n")
    w(f"  episodes    {s['episodes']}\n  frames      {s['frames']}  ({s['duration_s']:.1f} s)\n")
    w(f"  tasks       {len(s['tasks'])}: " + "; ".join(repr(t) for t in s["tasks"]) + "\n")
    if s["metadata"]:
        w("  metadata    " + json.dumps(s["metadata"], sort_keys=True) + "\n")
    w("features:\n")
    for k, f in s["features"].items():
        names = f["names"] if f["dtype"] != "video" else None
        w(f"  {k:<32} {f['dtype']:<8} {tuple(f['shape'])!s:<14} {', '.join(names) if names else ''}\n")
    if s["videos"]:
        w("videos:\n")
        for k, v in s["videos"].items():
            w(
                f"  {k:<32} codec {v.get('video.codec', '?')}, {v.get('video.pix_fmt', '?')}, "
                f"{v.get('video.width', '?')}x{v.get('video.height', '?')} @ {v.get('video.fps', '?')} fps\n"
            )
    w("episodes:\n")
    w(f"  {'#':>4} {'frames':>7} {'s':>7} {'success':>8} {'mode':>6}  task\n")
    for e in s["per_episode"]:
        ok = {True: "yes", False: "no", None: "?"}[e["success"]] + (" (rec)" if e["recovered"] else "")
        w(
            f"  {e['episode_index']:>4} {e['length']:>7} {e['duration_s']:>7.2f} {ok:>8} {e['mode'] or '-':>6}  "
            f"{e['task']}\n"
        )


def main_info(config: InfoConfig, out: TextIO | None = None) -> int:
    out = out or sys.stdout
    s = summary(open_dataset(Path(config.path).expanduser()))
    if config.as_json:
        out.write(json.dumps(s, indent=2) + "\n")
    else:
        print_info(s, out)
    return 0


def _run_info(args: argparse.Namespace) -> int:
    return main_info(InfoConfig(path=args.path, as_json=args.json))


# subcommand -> (add_arguments, run, help); `verify` and others register here.
SUBCOMMANDS: dict[str, tuple[Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int], str]] = {}


def dataset_root(text: str) -> str:
    """argparse type: a recorded dataset's folder (it holds meta/info.json)."""
    path = Path(text).expanduser()
    if path.is_file():
        raise argparse.ArgumentTypeError(f"{text!r} is a file; give the dataset's folder (it holds meta/info.json)")
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r}: no such folder; give a dataset recorded by `igbt record`")
    if not (path / "meta" / "info.json").is_file():
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a LeRobot dataset (no meta/info.json); give the folder `igbt record --dataset` wrote"
        )
    return text


def _add_info(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", type=dataset_root, help="the dataset's root directory (holds meta/info.json)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")


SUBCOMMANDS["info"] = (_add_info, _run_info, "print episodes, frames, features, rates")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="dataset_command", metavar="SUBCOMMAND")
    for name, (add, run, help_line) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_line)
        add(p)
        p.set_defaults(_dataset_run=run)


def run(args: argparse.Namespace) -> int:
    sub_run = getattr(args, "_dataset_run", None)
    if sub_run is None:
        print("igbt dataset: give a subcommand: " + ", ".join(SUBCOMMANDS), file=sys.stderr)
        return 2
    return int(sub_run(args))
