"""igbt-teleop's LeRobot plugin: ``igbt_follower`` (a Robot) and, through lerobot_teleoperator_igbt
(same distribution), ``igbt_leader`` (a Teleoperator). LeRobot's register_third_party_plugins()
imports this package by its distribution's name, which registers both (docs/lerobot.md)."""

import lerobot_teleoperator_igbt  # noqa: F401  (registers igbt_leader)

from .config_igbt_follower import IgbtFollowerConfig
from .igbt_follower import IgbtFollower
from .rig_client import RigClient, RigStateError

__all__ = ["IgbtFollower", "IgbtFollowerConfig", "RigClient", "RigStateError"]
