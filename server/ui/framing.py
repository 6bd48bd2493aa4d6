"""Where the UI's camera opens: every arm in view, beside the control panel, at both design sizes.

Pure geometry (numpy), no viser: :func:`frame` picks the camera's target and distance along a
fixed viewing direction so that given points (the arms' bounding boxes) project inside the part of
the page the 3D view is not covered in, for each :class:`Viewport`. viser's floating control panel
lies over the right of the canvas and its title bar over the top; three.js's field of view is
vertical, so the horizontal one depends on the page's aspect.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: viser 1.1's "medium" control panel is 20 em of 16 px, floating 1 em from the page's right edge.
PANEL_PX = 20 * 16 + 16
#: The title bar (the logo) over the top of the canvas.
TITLE_PX = 56
#: three.js's default vertical field of view, which viser's initial camera keeps.
FOV_RAD = np.deg2rad(75.0)


@dataclass(frozen=True)
class Viewport:
    """A page size, and what covers the 3D view's edges (px)."""

    width_px: int
    height_px: int
    right_px: int = PANEL_PX
    top_px: int = TITLE_PX

    @property
    def aspect(self) -> float:
        return self.width_px / self.height_px

    def visible_ndc(self, margin: float = 0.0) -> tuple[float, float, float, float]:
        """The uncovered part of the canvas in normalised device coordinates: x0, x1, y0, y1."""
        return (
            -1.0 + margin,
            1.0 - 2.0 * self.right_px / self.width_px - margin,
            -1.0 + margin,
            1.0 - 2.0 * self.top_px / self.height_px - margin,
        )


#: The sizes the UI is laid out for (issue 18 part 6): a 13" laptop and a desktop monitor.
DESIGN_VIEWPORTS = (Viewport(1280, 800), Viewport(1920, 1080))


def camera_basis(position: np.ndarray, look_at: np.ndarray, up: Sequence[float]) -> np.ndarray:
    """Rows: the camera's right, up and forward unit vectors (world frame)."""
    f = np.asarray(look_at, dtype=float) - np.asarray(position, dtype=float)
    f /= np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, dtype=float))
    r /= np.linalg.norm(r)
    return np.array([r, np.cross(r, f), f])


def project_ndc(
    points_m: np.ndarray,
    position: np.ndarray,
    look_at: np.ndarray,
    up: Sequence[float],
    aspect: float,
    fov_rad: float = FOV_RAD,
) -> np.ndarray:
    """(k, 3) world points -> (k, 2) normalised device coordinates of a perspective camera.

    Points behind the camera get NaN (they are not in view).
    """
    cam = (np.asarray(points_m, dtype=float) - np.asarray(position, dtype=float)) @ camera_basis(
        position, look_at, up
    ).T
    depth = np.where(cam[:, 2] > 1e-9, cam[:, 2], np.nan)
    t = np.tan(fov_rad / 2.0)
    return np.column_stack([cam[:, 0] / (depth * t * aspect), cam[:, 1] / (depth * t)])


def in_view(points_m: np.ndarray, position, look_at, up, viewport: Viewport, margin: float = 0.0) -> np.ndarray:
    """Per point: True when it projects inside the viewport's uncovered part."""
    ndc = project_ndc(points_m, position, look_at, up, viewport.aspect)
    x0, x1, y0, y1 = viewport.visible_ndc(margin)
    with np.errstate(invalid="ignore"):
        return (ndc[:, 0] >= x0) & (ndc[:, 0] <= x1) & (ndc[:, 1] >= y0) & (ndc[:, 1] <= y1)


def frame(
    points_m: np.ndarray,
    direction: Sequence[float],
    viewports: Sequence[Viewport] = DESIGN_VIEWPORTS,
    up: Sequence[float] = (0.0, 0.0, 1.0),
    margin: float = 0.08,
    fov_rad: float = FOV_RAD,
) -> tuple[np.ndarray, np.ndarray]:
    """Camera (position, look_at) looking along ``direction`` (camera -> scene), as close as it can
    be with every point inside the uncovered part of each viewport, ``margin`` (NDC) from its edges.

    In angular coordinates (x / depth / tan(fov/2), which do not depend on the aspect) each
    viewport allows a rectangle [a0, a1] x [b0, b1]; the points must fit the intersection of them
    all. With the camera's right r, up u and forward f fixed, "point p at angle <= a1" is
    ``(p - C).r <= a1 tan(fov/2) (p - C).f``: linear in the camera position C. So the four edges are
    four half-spaces for C, and the closest camera (largest C.f) has a closed form: the depth is
    set by the tighter axis, and the sideways position is the middle of what is left on the other.
    """
    pts = np.asarray(points_m, dtype=float)
    boxes = []
    for vp in viewports:
        x0, x1, y0, y1 = vp.visible_ndc(margin)
        boxes.append((x0 * vp.aspect, x1 * vp.aspect, y0, y1))
    a0, a1 = max(b[0] for b in boxes), min(b[1] for b in boxes)
    b0, b1 = max(b[2] for b in boxes), min(b[3] for b in boxes)
    t = np.tan(fov_rad / 2.0)
    f = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    r, u, f = camera_basis(np.zeros(3), f, up)
    # For each edge n.C >= h with h the most demanding point: n = r - a1 t f (right), -r + a0 t f
    # (left), u - b1 t f (top), -u + b0 t f (bottom). In C = x r + y u + z f they read
    # x - a1 t z >= h_r, -x + a0 t z >= h_l, y - b1 t z >= h_t, -y + b0 t z >= h_b.
    h_r = float((pts @ (r - a1 * t * f)).max())
    h_l = float((pts @ (-r + a0 * t * f)).max())
    h_t = float((pts @ (u - b1 * t * f)).max())
    h_b = float((pts @ (-u + b0 * t * f)).max())
    z = min(-(h_r + h_l) / ((a1 - a0) * t), -(h_t + h_b) / ((b1 - b0) * t))
    x = ((h_r + a1 * t * z) + (a0 * t * z - h_l)) / 2.0
    y = ((h_t + b1 * t * z) + (b0 * t * z - h_b)) / 2.0
    position = x * r + y * u + z * f
    depth = float((pts.mean(axis=0) - position) @ f)  # orbit about the points' depth
    return position, position + max(depth, 1e-3) * f
