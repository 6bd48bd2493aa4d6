"""The configuration of ``igbt_leader`` (``--teleop.type=igbt_leader``), docs/lerobot.md."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.teleoperators import TeleoperatorConfig


@TeleoperatorConfig.register_subclass("igbt_leader")
@dataclass(kw_only=True)
class IgbtLeaderConfig(TeleoperatorConfig):
    rig_config: str = "xm430_pair"
    """The running rig's config: a shipped rig's name or a TOML path (the same as the robot's)."""
    endpoint: str = "tcp/127.0.0.1:7447"
    """The rig's Zenoh router."""
    arms: list[str] = field(default_factory=list)
    """The leader arms to read; empty: every pair's leader (features ``<pair>_<joint>.pos`` with more
    than one, named after the follower's joints: the keys igbt_follower expects)."""
    max_state_age_s: float = 0.5
    """get_action raises when a leader's state is older than this."""
    connect_timeout_s: float = 10.0
    """connect() waits this long for the first state of every leader arm."""
