"""``igbt_leader``: the leader side of a running igbt rig as a LeRobot Teleoperator (docs/lerobot.md).

Shipped in the lerobot_robot_igbt distribution, whose import registers it too."""

from .config_igbt_leader import IgbtLeaderConfig
from .igbt_leader import IgbtLeader

__all__ = ["IgbtLeader", "IgbtLeaderConfig"]
