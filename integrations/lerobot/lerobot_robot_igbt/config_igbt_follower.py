"""The configuration of ``igbt_follower`` (``--robot.type=igbt_follower``), docs/lerobot.md."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.cameras import CameraConfig
from lerobot.robots import RobotConfig


@RobotConfig.register_subclass("igbt_follower")
@dataclass(kw_only=True)
class IgbtFollowerConfig(RobotConfig):
    rig_config: str = "xm430_pair"
    """The running rig's config: a shipped rig's name (xm430_pair, koch, aloha, ...) or a TOML path.
    It names the rig's keys and the joints; it must be the file the rig runs with."""
    endpoint: str = "tcp/127.0.0.1:7447"
    """The rig's Zenoh router (`igbt demo` listens on tcp/127.0.0.1:7447)."""
    arms: list[str] = field(default_factory=list)
    """The follower arms to observe; empty: every pair's follower. With more than one arm the
    features are named ``<pair>_<joint>.pos`` etc. (ALOHA: ``left_waist.pos``), with one
    ``<joint>.pos``: the same keys as igbt_leader's actions with the matching leader arms."""
    max_state_age_s: float = 0.5
    """get_observation raises when an arm's state or the coordinator's status is older than this."""
    connect_timeout_s: float = 10.0
    """connect() waits this long for the first state of every arm and the coordinator's status (and,
    with wait_following, for the follower to be driven)."""
    wait_following: bool = True
    """connect() also waits until no follower arm holds and the coordinator gates none of their pairs
    off (a rig still starting, or stopped from its UI); False: connect to a held rig too."""
    drive: str = "teleop"
    """What drives the follower while LeRobot runs: ``teleop`` (the rig's leader, under its law;
    send_action sends nothing) or ``policy`` (connect() switches the pairs to the coordinator's
    policy source, send_action sends each action as the follower's target, through the agents'
    safety, and the leader mirrors the follower with a low current limit; disconnect() hands back
    to teleop)."""
    dagger_features: bool = False
    """With drive=policy, the observations also hold ``intervention`` (1.0 while the operator has
    taken over) and per joint ``.executed`` (the follower's goal as its agent wrote it): the data
    DAgger-style training needs. Off by default: a policy trained on teleop recordings must get the
    state it was trained on (LeRobot puts every such value into ``observation.state``, and a longer
    state fails the policy's normalizer); a policy trained with them gets them as inputs."""
    policy_rate_hz: float = 0.0
    """With drive=policy: the rate send_action is called at (LeRobot's --fps), which sets the
    coordinator's interpolation period; 0: the coordinator estimates it from the arrivals."""
    camera_timeout_ms: float = 1000.0
    """How long get_observation waits for each camera's next frame before it raises. LeRobot's own
    default, 200 ms, ended a recording on this two-core machine under load (a pipe-fed camera,
    the rig and the policy on the same cores)."""
    cameras: dict[str, CameraConfig] = field(default_factory=dict)
    """LeRobot's own camera configs (opencv, realsense, ...), read by LeRobot's camera classes; each
    needs width and height. An opencv camera may be a video file or named pipe (docs/lerobot.md)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.drive not in ("teleop", "policy"):
            raise ValueError(f"drive must be 'teleop' or 'policy', got {self.drive!r}")
        if not (0.0 < self.camera_timeout_ms <= 60_000.0):
            raise ValueError(f"camera_timeout_ms must be within (0, 60000], got {self.camera_timeout_ms}")
        if not (0.0 <= self.policy_rate_hz <= 1e4):
            raise ValueError(f"policy_rate_hz must be within 0..10000, got {self.policy_rate_hz}")
