"""``igbt_leader``: the leader side of a running igbt rig as a LeRobot ``Teleoperator``."""

from __future__ import annotations

from typing import Any

from lerobot.teleoperators import Teleoperator
from lerobot_robot_igbt.rig_client import Joint, RigClient, rig_from, side_joints

from .config_igbt_leader import IgbtLeaderConfig


class IgbtLeader(Teleoperator):
    """Actions: per joint ``.pos`` (rad), the leader's present position in the follower's space:
    ``beta * q_leader``, the goal the rig's coordinator derives for the follower from the leader
    (before the follower agent's clamps), with the pair's ``beta`` from the rig config.

    The keys are igbt_follower's (the follower's joint names, ``<pair>_<joint>.pos`` with several
    arms) and so are the units, so lerobot-teleoperate and lerobot-record pair igbt_leader with
    igbt_follower without a processor, and a dataset's ``action`` is a follower goal (Koch's
    gripper: beta 2.04) that a policy can send back and ``igbt replay --drive`` can drive.
    """

    config_class = IgbtLeaderConfig
    name = "igbt_leader"

    def __init__(self, config: IgbtLeaderConfig) -> None:
        super().__init__(config)
        self.config = config
        self.rig = rig_from(config.rig_config)
        self.joints: list[Joint] = side_joints(self.rig, "leader", config.arms)
        self.arm_names = list(dict.fromkeys(j.arm for j in self.joints))
        self.client = RigClient(self.rig, config.endpoint, self.arm_names)

    @property
    def action_features(self) -> dict[str, type]:
        return {f"{j.feature}.pos": float for j in self.joints}

    @property
    def feedback_features(self) -> dict[str, type]:
        """None: the force feedback never goes through LeRobot (see send_feedback)."""
        return {}

    @property
    def is_connected(self) -> bool:
        return self.client.is_open

    def connect(self, calibrate: bool = True) -> None:
        """Opens the Zenoh session to the rig and waits for the first state of each leader arm."""
        if self.client.is_open:
            raise RuntimeError(f"{self} is already connected")
        self.client.open(self.config.connect_timeout_s)

    @property
    def is_calibrated(self) -> bool:
        """Always True: the rig's agents calibrate the arms, not LeRobot."""
        return True

    def calibrate(self) -> None:
        """A no-op: the rig calibrates itself."""

    def configure(self) -> None:
        """A no-op: the rig's config configures the servos."""

    def get_action(self) -> dict[str, float]:
        """The leader's newest joint positions times the pair's beta (rad, the follower's goal);
        RigStateError when older than max_state_age_s."""
        if not self.client.is_open:
            raise RuntimeError(f"{self} is not connected")
        states = {arm: self.client.state(arm, self.config.max_state_age_s) for arm in self.arm_names}
        return {f"{j.feature}.pos": j.beta * float(states[j.arm].q_rad[j.index]) for j in self.joints}

    def disconnect(self) -> None:
        if not self.client.is_open:
            raise RuntimeError(f"{self} is not connected")
        self.client.close()

    def send_feedback(self, feedback: dict[str, Any]) -> None:
        """A no-op, on purpose: the force feedback runs inside the rig at its own rate.

        The coordinator computes the IGBT gate from the follower's current on every follower state
        and the leader's agent applies it on its next bus tick (100 Hz-1 kHz, a few ms end to end).
        Feedback through LeRobot's loop, at its fps, would be both late and a second law fighting
        the first, so whatever comes here is dropped.
        """
