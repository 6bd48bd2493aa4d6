"""``igbt_follower``: the follower side of a running igbt rig as a LeRobot ``Robot``.

A Zenoh client, nothing more: the rig's coordinator drives the follower from the leader under the
IGBT law (or SPBT/FRBT) at the agents' own rate, 100 Hz-1 kHz, and sends the force feedback to the
leader. LeRobot's loop (lerobot-teleoperate, lerobot-record) only samples the rig at its fps.

With ``drive="policy"`` a policy drives the follower instead (LeRobot's policy loop,
``lerobot-record --policy.path=...``): connect() switches the follower's pairs to the coordinator's
policy source, send_action publishes each action as a ``PolicyAction`` (the coordinator
interpolates between them, guards the start pose and holds the follower when they stop), and
disconnect() hands back to teleop.
"""

from __future__ import annotations

import dataclasses
import math
import os
import stat
import time
from pathlib import Path
from typing import Any

from lerobot.cameras import CameraConfig
from lerobot.cameras.utils import make_cameras_from_configs
from lerobot.robots import Robot

from .config_igbt_follower import IgbtFollowerConfig
from .rig_client import Joint, RigClient, RigStateError, pair_of, rig_from, side_joints

SOURCE_SWITCH_TIMEOUT_S = 5.0
"""How long connect() / disconnect() wait for the coordinator to report the pairs' new source."""


class IgbtFollower(Robot):
    """Observations: per joint ``.pos`` (rad), ``.vel`` (rad/s), ``.cur`` (A, Present Current) and
    ``.gate`` (A, the IGBT gate of the joint's pair: how much of the follower's force the leader
    feels), plus one image per camera. Actions: per joint ``.pos`` (rad)."""

    config_class = IgbtFollowerConfig
    name = "igbt_follower"

    def __init__(self, config: IgbtFollowerConfig) -> None:
        super().__init__(config)
        self.config = config
        self.rig = rig_from(config.rig_config)
        self.joints: list[Joint] = side_joints(self.rig, "follower", config.arms)
        self.arm_names = list(dict.fromkeys(j.arm for j in self.joints))
        self.pairs = {arm: pair_of(self.rig, arm) for arm in self.arm_names}
        self.client = RigClient(self.rig, config.endpoint, self.arm_names)
        self._limits = {
            arm: (
                [j.min_rad for j in self.rig.arms[arm].bus.joints],
                [j.max_rad for j in self.rig.arms[arm].bus.joints],
            )
            for arm in self.arm_names
        }
        for name, cam in config.cameras.items():
            if not cam.width or not cam.height:
                raise ValueError(
                    f"camera {name!r} needs width and height: they are the shape of its images in the "
                    "features (and the dataset), known before it connects"
                )
        self.cameras = make_cameras_from_configs({n: camera_source_config(c) for n, c in config.cameras.items()})
        self._dagger = config.drive == "policy" and config.dagger_features

    @property
    def _joint_features(self) -> dict[str, type]:
        feats: dict[str, type] = {f"{j.feature}.{q}": float for j in self.joints for q in ("pos", "vel", "cur", "gate")}
        if self._dagger:  # DAgger data: who drove each frame, and what was executed
            feats |= {f"{j.feature}.executed": float for j in self.joints}
            feats["intervention"] = float
        return feats

    @property
    def observation_features(self) -> dict[str, Any]:
        cams = {name: (c.height, c.width, 3) for name, c in self.config.cameras.items()}
        return {**self._joint_features, **cams}

    @property
    def action_features(self) -> dict[str, type]:
        return {f"{j.feature}.pos": float for j in self.joints}

    @property
    def is_connected(self) -> bool:
        return self.client.is_open and all(c.is_connected for c in self.cameras.values())

    def connect(self, calibrate: bool = True) -> None:
        """Opens the Zenoh session to the rig, waits for its first states and (``wait_following``)
        until the coordinator drives every follower arm; connects the cameras.

        Both waits share ``connect_timeout_s``; a rig that is up but holds raises RigStateError
        with the hold's reason, and the session is closed again.
        """
        if self.client.is_open:
            raise RuntimeError(f"{self} is already connected")
        deadline = time.monotonic() + self.config.connect_timeout_s
        self.client.open(self.config.connect_timeout_s)
        if self.config.wait_following:
            try:
                self.client.wait_following(self.pairs, max(0.0, deadline - time.monotonic()))
            except RigStateError:
                self.client.close()
                raise
        if self.config.drive == "policy":
            try:
                self._switch("policy", max(SOURCE_SWITCH_TIMEOUT_S, deadline - time.monotonic()))
            except BaseException:
                self._hand_back()
                self.client.close()
                raise
        try:
            for name, cam in self.cameras.items():
                cam.connect()
                want = self.config.cameras[name]
                if (cam.width, cam.height) != (want.width, want.height):
                    raise ValueError(
                        f"camera {name!r} ({cam}) gives {cam.width}x{cam.height} images, its config says "
                        f"{want.width}x{want.height}: set width and height to the source's size"
                    )
        except BaseException:
            for cam in self.cameras.values():
                if cam.is_connected:
                    cam.disconnect()
            self.client.close()
            raise

    @property
    def is_calibrated(self) -> bool:
        """Always True: the rig's agents calibrate the arms (`igbt calibrate`), not LeRobot."""
        return True

    def calibrate(self) -> None:
        """A no-op: the rig calibrates itself."""

    def configure(self) -> None:
        """A no-op: the rig's config configures the servos."""

    def get_observation(self) -> dict[str, Any]:
        """The newest state of each follower arm and the gate of its pair.

        Raises RigStateError when a state or the coordinator's status is older than max_state_age_s.
        """
        if not self.client.is_open:
            raise RuntimeError(f"{self} is not connected")
        age = self.config.max_state_age_s
        states = {arm: self.client.state(arm, age) for arm in self.arm_names}
        status = self.client.status(age)
        gates = {p.name: p.gate_a for p in status.pairs}
        obs: dict[str, Any] = {}
        for j in self.joints:
            st = states[j.arm]
            gate = gates.get(self.pairs[j.arm])
            if gate is None:
                raise RigStateError(f"the coordinator's status has no pair {self.pairs[j.arm]}")
            obs[f"{j.feature}.pos"] = float(st.q_rad[j.index])
            obs[f"{j.feature}.vel"] = float(st.dq_rad_s[j.index])
            obs[f"{j.feature}.cur"] = float(st.current_a[j.index])
            obs[f"{j.feature}.gate"] = float(gate[j.index])
            if self._dagger:
                obs[f"{j.feature}.executed"] = float(st.goal_position_rad[j.index])
        if self._dagger:
            pairs = {p.name: p for p in status.pairs}
            obs["intervention"] = float(any(pairs[p].intervention for p in self._pair_names() if p in pairs))
        for name, cam in self.cameras.items():
            obs[name] = cam.async_read(timeout_ms=self.config.camera_timeout_ms)
        return obs

    def _pair_names(self) -> list[str]:
        return list(dict.fromkeys(self.pairs.values()))

    def _switch(self, source: str, timeout_s: float) -> None:
        for pair in self._pair_names():
            self.client.control(pair=pair, source=source)
        if not self.client.wait_source(self._pair_names(), source, timeout_s):
            raise RigStateError(
                f"the coordinator of rig {self.rig.name} did not switch pairs {', '.join(self._pair_names())} "
                f"to the {source} source within {timeout_s:g} s (now: {self.client.sources()})"
            )

    def _hand_back(self) -> None:
        """Back to teleop (best effort: a rig that is gone has nothing to hand back to)."""
        try:
            self._switch("teleop", SOURCE_SWITCH_TIMEOUT_S)
        except Exception:  # noqa: BLE001 - disconnecting must not fail on a rig that is already gone
            pass

    def send_action(self, action: dict[str, Any]) -> dict[str, Any]:
        """``drive="teleop"``: returns the action the follower actually executes; sends nothing.
        ``drive="policy"``: sends the action as the follower's target and returns what was sent.

        In teleoperation the rig's coordinator already drives the follower from the leader at the
        agents' rate, so the action LeRobot computed from the leader (``igbt_leader``) is not sent:
        sending it would fight the coordinator. What comes back is the follower's goal position
        as its agent wrote it this tick (after its clamps), which is what lerobot-record stores as
        the frame's action.

        With a policy, every ``<joint>.pos`` of the action (rad) is clamped to the follower's joint
        limits and published as a ``PolicyAction`` per follower arm; the coordinator makes a path
        of them at the agents' rate (no steps), guards the start pose, and holds the follower when
        no action came within its policy deadman (0.25 s). A missing joint or a non-finite value
        raises ValueError and sends nothing for that call.
        """
        if not self.client.is_open:
            raise RuntimeError(f"{self} is not connected")
        if self.config.drive == "policy":
            return self._send_policy_action(action)
        age = self.config.max_state_age_s
        states = {arm: self.client.state(arm, age) for arm in self.arm_names}
        return {f"{j.feature}.pos": float(states[j.arm].goal_position_rad[j.index]) for j in self.joints}

    def _send_policy_action(self, action: dict[str, Any]) -> dict[str, Any]:
        targets: dict[str, list[float]] = {arm: [0.0] * len(self._limits[arm][0]) for arm in self.arm_names}
        sent: dict[str, Any] = {}
        for j in self.joints:
            name = f"{j.feature}.pos"
            if name not in action:
                raise ValueError(f"the action has no {name!r} (igbt_follower's actions: {list(self.action_features)})")
            value = float(action[name])
            if not math.isfinite(value):
                raise ValueError(f"the action's {name!r} is {value}, not a finite angle in rad; nothing sent")
            lo, hi = self._limits[j.arm][0][j.index], self._limits[j.arm][1][j.index]
            value = min(max(value, lo), hi)
            targets[j.arm][j.index] = value
            sent[name] = value
        for arm, target in targets.items():
            self.client.act(arm, target, self.config.policy_rate_hz)
        return sent

    def disconnect(self) -> None:
        if not self.client.is_open:
            raise RuntimeError(f"{self} is not connected")
        if self.config.drive == "policy":
            self._hand_back()
        self.client.close()
        for cam in self.cameras.values():
            cam.disconnect()


def _is_file_source(path: Any) -> bool:
    """A video file or named pipe, not a device (/dev/video0 is a character device)."""
    if isinstance(path, int):
        return False
    try:
        mode = os.stat(Path(path)).st_mode
    except (OSError, TypeError, ValueError):
        return False
    return stat.S_ISREG(mode) or stat.S_ISFIFO(mode)


def camera_source_config(cfg: CameraConfig) -> CameraConfig:
    """The config LeRobot's camera class gets.

    LeRobot's OpenCVCamera sets the size and rate it is given on the capture and refuses to connect
    when that fails, which it always does on a video file or a named pipe (cv2's ``set()`` returns
    False there). For such a source the camera gets the config with width, height and fps unset, so
    that it takes the source's own; the given width and height still name the features' image
    shape, and connect() checks the source's size against them. Every other config goes as it is.
    """
    if cfg.type == "opencv" and _is_file_source(getattr(cfg, "index_or_path", None)):
        return dataclasses.replace(cfg, width=None, height=None, fps=None)
    return cfg
