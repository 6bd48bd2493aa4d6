"""A scripted policy that replays a recorded episode: ``igbt rollout --episode DATASET[:N]``.

The policy's target at ``obs.t_s`` is the episode's recorded follower goal (``action``) at that
time since the episode's start, linear between frames; after the episode's last frame it returns
None and the rollout ends. It drives the follower through the same path as any policy (the
coordinator's start-pose guard, the policy deadman, the agent's clamps), so an episode recorded
by ``igbt record`` (or by ``lerobot-record`` through the plugin) is a reference rollout: the
follower should retrace it, and an operator can take over and hand back on the way.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.config import PairConfig, RigConfig
from agents.errors import IgbtError
from server.recording.reader import open_dataset
from server.recording.replay_model import EpisodeModel


def parse_spec(spec: str) -> tuple[Path, int]:
    """``DATASET`` or ``DATASET:N`` (episode N, default 0)."""
    root, sep, index = spec.rpartition(":")
    if sep and index.isdigit():
        return Path(root), int(index)
    return Path(spec), 0


class EpisodePolicy:
    """The recorded goals of one follower, as a function of time (a :data:`server.rollout.Policy`)."""

    def __init__(self, t_s: np.ndarray, goals_rad: np.ndarray) -> None:
        self.t_s = np.asarray(t_s, dtype=float) - float(t_s[0])
        self.goals_rad = np.asarray(goals_rad, dtype=float)
        if self.goals_rad.ndim != 2 or len(self.goals_rad) != len(self.t_s) or not len(self.t_s):
            raise ValueError(f"an episode needs one goal row per frame: {self.goals_rad.shape} for {len(self.t_s)}")

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def __call__(self, obs) -> list[float] | None:
        if obs.t_s > self.duration_s:
            return None
        return [float(np.interp(obs.t_s, self.t_s, col)) for col in self.goals_rad.T]


def episode_policy(spec: str, rig: RigConfig, pair: PairConfig) -> EpisodePolicy:
    """The policy of ``--episode spec`` for ``pair``'s follower; an error names what is wrong."""
    root, index = parse_spec(spec)
    try:
        model = EpisodeModel(open_dataset(root), index, rig)
        goals = model.follower_path(pair.follower)
    except StopIteration:
        raise IgbtError(f"--episode {spec}: the episode has no follower {pair.follower!r} (another rig's?)") from None
    return EpisodePolicy(model.t_s, goals)
