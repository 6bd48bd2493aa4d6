"""Datasets that LeRobot's own recorder (lerobot-record) wrote through igbt-teleop's LeRobot plugin.

The plugin (integrations/lerobot, docs/lerobot.md) names LeRobot features its own way: ``action``
holds ``<joint>.pos`` (igbt_leader's action, the follower's goal ``beta * q_leader``) and
``observation.state`` holds ``<joint>.pos``, ``.vel``, ``.cur`` and ``.gate`` of the follower,
joint by joint; with several follower arms every joint is ``<pair>_<joint>``. Such a dataset has no
``meta/igbt.json``, so the rig it was recorded on is not in it, and it holds only the arms
LeRobot's robot was given (``--robot.arms``).

:func:`plugin_episode` maps one episode onto the product's own layout (server/recording/features.py)
for the arms it holds, so that ``igbt replay`` shows and drives it like one of its own:

==========================  ====================================================================
product feature             from the plugin's dataset
==========================  ====================================================================
observation.state           ``<joint>.pos``
observation.velocity        ``<joint>.vel``
observation.effort          ``<joint>.cur``
observation.gate            ``<joint>.gate``
observation.leader.state    ``action / beta`` (the leader's own position)
action                      ``action`` (the follower's goal)
observation.leader.effort   not recorded: NaN
observation.feedforward     not recorded: NaN
observation.mode            not recorded: NaN (the episode's mode reads "not recorded")
==========================  ====================================================================
"""

from __future__ import annotations

import numpy as np

from agents.config import PairConfig, RigConfig
from server.recording.features import Layout, PairSlice
from server.recording.lerobot_meta import DatasetError, Feature
from server.recording.reader import Dataset

NOT_RECORDED = "not recorded"


def is_plugin_dataset(dataset: Dataset) -> bool:
    """True for a dataset the plugin's features name (``<joint>.pos`` actions), whoever wrote it."""
    action = dataset.features.get("action")
    names = action.names if action is not None else None
    return bool(names) and all(str(n).endswith(".pos") for n in names or [])


def plugin_rig_hint(dataset: Dataset) -> str:
    """What to tell a user whose plugin dataset names no rig config."""
    return (
        f"{dataset.root} was written by lerobot-record through the igbt LeRobot plugin "
        f"(robot type {dataset.robot_type}), which does not store the rig: pass --config with the rig "
        "the recording ran on (the plugin's --robot.rig_config, e.g. --config koch)"
    )


def _pairs_of(rig: RigConfig, stems: list[str]) -> list[PairConfig]:
    """The rig's pairs whose follower joints the action stems (names less ``.pos``) name, in order."""
    for pair in rig.pairs:  # one arm: bare joint names
        if stems == rig.arm(pair.follower).joint_names:
            same = [p.name for p in rig.pairs if rig.arm(p.follower).joint_names == stems]
            if len(same) > 1:
                raise DatasetError(
                    f"the dataset's actions name one arm's joints ({', '.join(stems)}) and rig {rig.name!r} has "
                    f"{len(same)} pairs with those joints ({', '.join(same)}): it does not say which follower it "
                    "recorded, so it cannot be replayed. Record with every follower arm (the plugin then names "
                    "the joints <pair>_<joint>), or replay with a rig config of that one pair"
                )
            return [pair]
    out: list[PairConfig] = []
    i = 0
    while i < len(stems):
        for pair in rig.pairs:
            want = [f"{pair.name}_{j}" for j in rig.arm(pair.follower).joint_names]
            if stems[i : i + len(want)] == want and pair not in out:
                out.append(pair)
                i += len(want)
                break
        else:
            raise DatasetError(
                f"the dataset's action {stems[i]}.pos is no joint of a follower of rig {rig.name!r} "
                f"({rig.path}) as the igbt plugin names them ('<joint>' with one arm, '<pair>_<joint>' with "
                "several): pass --config with the rig config the dataset was recorded with"
            )
    return out


def plugin_episode(dataset: Dataset, episode: int, rig: RigConfig) -> tuple[Layout, dict[str, np.ndarray], np.ndarray]:
    """The layout of the recorded pairs, the episode's frames in the product's features and their
    timestamps (s since the episode start)."""
    action = dataset.features["action"]
    stems = [str(n).removesuffix(".pos") for n in action.names or []]
    pairs = _pairs_of(rig, stems)
    state = dataset.features.get("observation.state")
    obs_names = [str(n) for n in (state.names or [])] if state is not None else []
    missing = [f"{s}.pos" for s in stems if f"{s}.pos" not in obs_names]
    if missing:
        raise DatasetError(
            f"{dataset.root}: observation.state has no {', '.join(missing)}: it was not recorded by "
            "igbt_follower, so the follower's path is unknown"
        )
    frames = dataset.frames(episode)
    n = len(frames["timestamp"])
    if n == 0:
        raise DatasetError(f"episode {episode} of {dataset.root} has no frames")
    obs = np.asarray(frames["observation.state"], dtype=float).reshape(n, -1)
    act = np.asarray(frames["action"], dtype=float).reshape(n, -1)
    col = {name: k for k, name in enumerate(obs_names)}

    def quantity(q: str) -> np.ndarray:
        return np.stack([obs[:, col[f"{s}.{q}"]] if f"{s}.{q}" in col else np.full(n, np.nan) for s in stems], axis=1)

    beta = np.concatenate(
        [
            np.asarray(p.beta if p.beta is not None else [1.0] * len(rig.arm(p.follower).joint_names), dtype=float)
            for p in pairs
        ]
    )
    slices, start = [], 0
    for p in pairs:
        stop = start + len(rig.arm(p.follower).joint_names)
        slices.append(PairSlice(p.name, p.leader, p.follower, start, stop))
        start = stop
    vec = lambda: Feature(dtype="float32", shape=(len(stems),), names=list(stems))  # noqa: E731
    data = {
        "observation.state": quantity("pos"),
        "observation.velocity": quantity("vel"),
        "observation.effort": quantity("cur"),
        "observation.gate": quantity("gate"),
        "observation.leader.state": act / beta,
        "observation.leader.effort": np.full((n, len(stems)), np.nan),
        "observation.feedforward": np.full((n, len(stems)), np.nan),
        "observation.mode": np.full((n, 1), np.nan),
        "action": act,
    }
    features = {k: vec() for k in data if k != "observation.mode"}
    features["observation.mode"] = Feature(dtype="float32", shape=(1,), names=["mode"])
    layout = Layout(features=features, pairs=slices, cameras=[], force_action=False)
    return layout, data, np.asarray(frames["timestamp"], dtype=float)
