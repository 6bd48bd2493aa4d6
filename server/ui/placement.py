"""Where an arm's base stands in the UI's 3D view: from the arm's ``base`` in the rig config
(agents.config.BasePose), ``igbt ui --place``, or the default row (server.ui.scene)."""

from __future__ import annotations

import math

import msgspec
import numpy as np


class Placement(msgspec.Struct, frozen=True, kw_only=True):
    """Position of an arm's base in the UI's world frame (z up) and its yaw about z."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0

    @classmethod
    def parse(cls, text: str) -> Placement:
        """``X,Y,Z`` or ``X,Y,Z,YAW_DEG`` in metres and degrees."""
        try:
            parts = [float(p) for p in text.split(",")]
        except ValueError:
            parts = []
        if len(parts) not in (3, 4) or not all(math.isfinite(p) for p in parts):
            raise ValueError(f"placement {text!r} needs X,Y,Z or X,Y,Z,YAW_DEG (finite numbers), e.g. 0,0.3,0,90")
        return cls(xyz_m=(parts[0], parts[1], parts[2]), yaw_deg=parts[3] if len(parts) == 4 else 0.0)

    @property
    def wxyz(self) -> np.ndarray:
        half = math.radians(self.yaw_deg) / 2
        return np.array([math.cos(half), 0.0, 0.0, math.sin(half)])
