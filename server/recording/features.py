"""What a recorded frame holds for a rig: the dataset's features and where each value comes from.

One rig gives one feature layout (``rig_layout``). Per frame, for every pair of the rig in
order (ALOHA: left then right), joint by joint:

==========================  ======  =============================================  ===========
feature                     unit    source                                         names
==========================  ======  =============================================  ===========
observation.state           rad     follower ``ArmState.q_rad``                     joints
observation.velocity        rad/s   follower ``ArmState.dq_rad_s``                  joints
observation.effort          A       follower ``ArmState.current_a``                 joints
observation.leader.state    rad     leader ``ArmState.q_rad``                       joints
observation.leader.effort   A       leader ``ArmState.current_a``                   joints
observation.gate            A       ``PairStatus.gate_a`` (the IGBT gate)           joints
observation.feedforward     A       ``PairStatus.feedforward_a``                    joints
observation.mode            -       0 SPBT, 1 FRBT, 2 IGBT (``CoordinatorStatus``)  ["mode"]
action                      rad     follower ``ArmState.goal_position_rad``         joints
                                    (the goal actually written, after clamps)
action.effort (optional)    A       leader ``ArmState.current_a`` (Bi-ACT style)    joints
observation.images.<cam>    RGB     the rig's ``[cameras.<cam>]``                   h, w, c
==========================  ======  =============================================  ===========

Joint names are the follower's (``shoulder_pan``), prefixed with the pair name when the rig
has several pairs (``left_waist``, ``right_waist``), as LeRobot's ALOHA datasets do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agents.config import RigConfig
from agents.messages import ArmState, CoordinatorStatus
from server.recording.lerobot_meta import Feature

MODES = ("spbt", "frbt", "igbt")

NUMERIC_UNITS = {
    "observation.state": "rad",
    "observation.velocity": "rad/s",
    "observation.effort": "A",
    "observation.leader.state": "rad",
    "observation.leader.effort": "A",
    "observation.gate": "A",
    "observation.feedforward": "A",
    "observation.mode": "0 spbt, 1 frbt, 2 igbt",
    "action": "rad",
    "action.effort": "A",
}


@dataclass(frozen=True)
class PairSlice:
    """One pair's place in the frame vectors."""

    pair: str
    leader: str
    follower: str
    start: int
    stop: int


@dataclass
class Layout:
    """The features of a rig's dataset and how to fill one frame from the newest messages."""

    features: dict[str, Feature]
    pairs: list[PairSlice]
    cameras: list[str]
    force_action: bool
    n: int = field(init=False)

    def __post_init__(self) -> None:
        self.n = self.pairs[-1].stop if self.pairs else 0

    def frame(self, states: dict[str, ArmState], status: CoordinatorStatus | None) -> dict[str, np.ndarray]:
        """The numeric part of one frame; raises KeyError naming an arm with no state yet."""
        out = {k: np.zeros(f.shape, dtype=np.float32) for k, f in self.features.items() if not f.is_video}
        by_pair = {p.name: p for p in status.pairs} if status is not None else {}
        for ps in self.pairs:
            sl = slice(ps.start, ps.stop)
            try:
                f, ld = states[ps.follower], states[ps.leader]
            except KeyError as exc:
                raise KeyError(f"no state from arm {exc.args[0]!r} yet") from None
            out["observation.state"][sl] = f.q_rad
            out["observation.velocity"][sl] = f.dq_rad_s
            out["observation.effort"][sl] = f.current_a
            out["observation.leader.state"][sl] = ld.q_rad
            out["observation.leader.effort"][sl] = ld.current_a
            out["action"][sl] = f.goal_position_rad
            if self.force_action:
                out["action.effort"][sl] = ld.current_a
            pst = by_pair.get(ps.pair)
            if pst is not None:
                out["observation.gate"][sl] = pst.gate_a
                out["observation.feedforward"][sl] = pst.feedforward_a
        if status is not None:
            out["observation.mode"][0] = MODES.index(status.mode)
        return out


def rig_layout(
    rig: RigConfig, force_action: bool | None = None, camera_shapes: dict[str, tuple[int, int]] | None = None
) -> Layout:
    """The layout for ``rig``; ``camera_shapes`` (name -> (height, width)) default to the config's."""
    force = rig.recording.force_action if force_action is None else force_action
    names: list[str] = []
    pairs: list[PairSlice] = []
    for pair in rig.pairs:
        joints = rig.arm(pair.follower).joint_names
        prefix = f"{pair.name}_" if len(rig.pairs) > 1 else ""
        pairs.append(PairSlice(pair.name, pair.leader, pair.follower, len(names), len(names) + len(joints)))
        names += [prefix + j for j in joints]
    n = len(names)
    vec = lambda: Feature(dtype="float32", shape=(n,), names=list(names))  # noqa: E731
    features = {
        k: vec()
        for k in (
            "observation.state",
            "observation.velocity",
            "observation.effort",
            "observation.leader.state",
            "observation.leader.effort",
            "observation.gate",
            "observation.feedforward",
        )
    }
    features["observation.mode"] = Feature(dtype="float32", shape=(1,), names=["mode"])
    features["action"] = vec()
    if force:
        features["action.effort"] = vec()
    shapes = (
        camera_shapes
        if camera_shapes is not None
        else {name: (cam.height_px, cam.width_px) for name, cam in rig.cameras.items()}
    )
    for name, (h, w) in shapes.items():
        features[f"observation.images.{name}"] = Feature(
            dtype="video", shape=(h, w, 3), names=["height", "width", "channels"]
        )
    return Layout(features=features, pairs=pairs, cameras=list(shapes), force_action=force)
