"""A small software renderer of the emulated scene, for the synthetic camera.

Each arm is drawn from its URDF's visual primitives (boxes and cylinders; a mesh is
drawn as its oriented bounding box), posed by pinocchio's forward kinematics at the
newest joint positions and placed where the UI places it
(:func:`server.ui.scene.default_placements`), in the UI's role colour
(:func:`server.ui.scene.role_rgb`). The emulated obstacles come from each arm's
``sim`` config as the UI draws them (:func:`server.ui.scene.add_obstacles`): boxes,
spheres and plane slabs, red and translucent. A floor grid lies at z = 0.

The camera is a pinhole at ``eye_m`` looking at ``target_m`` (z up) with a vertical
field of view ``fov_deg``. Faces are flat-shaded convex polygons, back faces are
culled, and the rest is drawn far to near (painter's algorithm) with OpenCV's
fixed-point polygon fill. The floor, the grid and the light are computed once; a
frame costs the forward kinematics plus one polygon fill per visible face.

Pixel convention (for tests that project points themselves): a camera-frame point
``(x right, y up, z forward)`` lands at column ``(W - 1) / 2 + f x / z`` and row
``(H - 1) / 2 - f y / z`` with ``f = (H / 2) / tan(fov / 2)``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pinocchio as pin
import yourdfpy

from agents.config import CameraConfig, RigConfig
from server.ui.placement import Placement
from server.ui.scene import (
    OBSTACLE_RGB,
    _frame_with_z,
    _reach_m,
    _single_link_walls,
    default_placements,
    load_urdf,
    role_rgb,
)

SHIFT = 4
"""Sub-pixel bits of OpenCV's polygon fill (smooth motion at low resolution)."""
NEAR_M = 0.02
BACKGROUND_RGB = (222, 226, 232)
FLOOR_RGB = (245, 246, 248)
GRID_RGB = (214, 217, 222)
SECTION_RGB = (176, 180, 188)
OBSTACLE_ALPHA = 0.55
PLANE_ALPHA = 0.3
AMBIENT = 0.45
"""Shade of a face turned away from the light; a face facing it is 1.0 (colour = role colour x shade)."""
CYLINDER_SEGMENTS = 12


def _box(size) -> tuple[np.ndarray, list[list[int]], np.ndarray]:
    """Vertices (8, 3), faces (6 quads, cyclic) and outward normals of a box centred at 0."""
    h = np.asarray(size, dtype=np.float64) / 2
    v = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64) * h
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    normals = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], dtype=np.float64)
    return v, faces, normals


def _cylinder(radius: float, length: float) -> tuple[np.ndarray, list[list[int]], np.ndarray]:
    """A prism of CYLINDER_SEGMENTS sides along z, centred at 0."""
    n = CYLINDER_SEGMENTS
    a = 2 * np.pi * np.arange(n) / n
    ring = np.column_stack([radius * np.cos(a), radius * np.sin(a)])
    v = np.vstack([np.column_stack([ring, np.full(n, -length / 2)]), np.column_stack([ring, np.full(n, length / 2)])])
    faces = [[i, (i + 1) % n, n + (i + 1) % n, n + i] for i in range(n)]
    mid = a + np.pi / n
    normals = [np.column_stack([np.cos(mid), np.sin(mid), np.zeros(n)])]
    faces += [list(range(n - 1, -1, -1)), list(range(n, 2 * n))]
    normals.append(np.array([[0, 0, -1.0], [0, 0, 1.0]]))
    return v, faces, np.vstack(normals)


def _visual_solids(urdf: yourdfpy.URDF, link: str) -> list[tuple[np.ndarray, np.ndarray, list[list[int]], np.ndarray]]:
    """(origin 4x4 in the link frame, vertices, faces, normals) per visual of ``link``."""
    out = []
    for vis in urdf.link_map[link].visuals:
        origin = vis.origin if vis.origin is not None else np.eye(4)
        g = vis.geometry
        if g.box is not None:
            out.append((origin, *_box(g.box.size)))
        elif g.cylinder is not None:
            out.append((origin, *_cylinder(g.cylinder.radius, g.cylinder.length)))
        elif g.sphere is not None:
            out.append((origin, *_box([2 * g.sphere.radius] * 3)))
        elif g.mesh is not None:
            obb = _mesh_obb(urdf, link, vis)
            if obb is not None:
                out.append((origin @ obb[0], *_box(obb[1])))
    return out


def _mesh_obb(urdf: yourdfpy.URDF, link: str, vis) -> tuple[np.ndarray, np.ndarray] | None:
    """The oriented bounding box (transform in the visual frame, extents) of a mesh visual, if loaded."""
    scene = urdf.scene
    if scene is None:
        return None
    for (parent, _child), data in scene.graph.transforms.edge_data.items():
        name = data.get("geometry")
        if (
            parent == link
            and name in scene.geometry
            and np.allclose(data.get("matrix", np.eye(4)), vis.origin if vis.origin is not None else np.eye(4))
        ):
            box = scene.geometry[name].bounding_box_oriented
            return np.asarray(box.primitive.transform), np.asarray(box.primitive.extents)
    return None


def _sticks(urdf: yourdfpy.URDF, link: str) -> list[tuple[np.ndarray, np.ndarray, list[list[int]], np.ndarray]]:
    """For a link without visuals: a 2 cm square stick from its frame to each child joint."""
    out = []
    for joint in urdf.joint_map.values():
        t = (joint.origin if joint.origin is not None else np.eye(4))[:3, 3]
        if joint.parent == link and np.linalg.norm(t) > 0.005:
            origin = np.eye(4)
            origin[:3, :3] = _frame_with_z(t)
            origin[:3, 3] = t / 2
            out.append((origin, *_box((0.02, 0.02, float(np.linalg.norm(t))))))
    return out


class ArmModel:
    """One arm's visual solids, gathered per body frame, and its forward kinematics."""

    def __init__(self, rig: RigConfig, name: str, urdf: yourdfpy.URDF, placement: Placement) -> None:
        arm = rig.arm(name)
        if arm.urdf is None:
            raise ValueError(f"arm {name!r} has no URDF to render")
        self.name = name
        self.rgb = np.asarray(role_rgb(arm), dtype=np.float64) * 255.0
        self.model = pin.buildModelFromUrdf(rig.resolve(arm.urdf))
        self.data = self.model.createData()
        self.neutral = pin.neutral(self.model)
        self.q_slots: list[tuple[int, int, int]] = []  # (bus index, idx_q, nq) per joint found in the model
        for k, joint in enumerate(arm.joint_names):
            jid = self.model.getJointId(joint)
            if jid < self.model.njoints:
                self.q_slots.append((k, self.model.joints[jid].idx_q, self.model.joints[jid].nq))
        yaw = math.radians(placement.yaw_deg)
        self.base = np.eye(4)
        self.base[:3, :3] = [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]]
        self.base[:3, 3] = placement.xyz_m
        frames: list[int] = []
        origins: list[np.ndarray] = []
        verts: list[np.ndarray] = []
        vpart: list[np.ndarray] = []
        faces: list[list[int]] = []
        normals: list[np.ndarray] = []
        fpart: list[int] = []
        n_v = 0
        for link in urdf.link_map:
            if not self.model.existFrame(link):
                continue
            fid = self.model.getFrameId(link)
            for origin, v, f, nrm in _visual_solids(urdf, link) or _sticks(urdf, link):
                p = len(frames)
                frames.append(fid)
                origins.append(origin)
                verts.append(v)
                vpart.append(np.full(len(v), p))
                faces += [[n_v + i for i in face] for face in f]
                normals.append(nrm)
                fpart += [p] * len(f)
                n_v += len(v)
        self.frames = frames
        self.origins = np.array(origins).reshape(-1, 4, 4)
        self.verts = np.vstack(verts) if verts else np.zeros((0, 3))
        self.vpart = np.concatenate(vpart) if vpart else np.zeros(0, dtype=int)
        self.faces = faces
        self.normals = np.vstack(normals) if normals else np.zeros((0, 3))
        self.fpart = np.asarray(fpart, dtype=int)
        # Face centroids as one matrix product of the vertices.
        self.centroid = np.zeros((len(faces), len(self.verts)))
        for i, face in enumerate(faces):
            self.centroid[i, face] = 1.0 / len(face)

    def q_model(self, q_rad: np.ndarray) -> np.ndarray:
        q = self.neutral.copy()
        for k, idx, nq in self.q_slots:
            if nq == 1:
                q[idx] = q_rad[k]
            else:  # continuous joint: (cos, sin)
                q[idx], q[idx + 1] = math.cos(q_rad[k]), math.sin(q_rad[k])
        return q

    def frame_pose(self, q_rad: np.ndarray, frame: str) -> np.ndarray:
        """World transform (4x4) of a URDF link frame at ``q_rad`` (bus order)."""
        pin.framesForwardKinematics(self.model, self.data, self.q_model(q_rad))
        return self.base @ self.data.oMf[self.model.getFrameId(frame)].homogeneous

    def solids_world(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World vertices (V, 3), face normals (F, 3) and face centroids (F, 3) at ``q_rad``."""
        pin.framesForwardKinematics(self.model, self.data, self.q_model(q_rad))
        oMf = self.data.oMf
        t = np.array([oMf[f].homogeneous for f in self.frames]).reshape(-1, 4, 4)
        t = self.base @ t @ self.origins
        rot, pos = t[:, :3, :3], t[:, :3, 3]
        v = np.einsum("vij,vj->vi", rot[self.vpart], self.verts) + pos[self.vpart]
        n = np.einsum("fij,fj->fi", rot[self.fpart], self.normals)
        return v, n, self.centroid @ v


class Pinhole:
    """The camera: world points -> pixel coordinates and depth."""

    def __init__(self, cam: CameraConfig) -> None:
        self.width, self.height = cam.width_px, cam.height_px
        self.eye = np.asarray(cam.eye_m, dtype=np.float64)
        fwd = np.asarray(cam.target_m, dtype=np.float64) - self.eye
        fwd /= max(float(np.linalg.norm(fwd)), 1e-9)
        helper = np.array([0.0, 0.0, 1.0]) if abs(fwd[2]) < 0.999 else np.array([0.0, 1.0, 0.0])
        right = np.cross(fwd, helper)
        right /= np.linalg.norm(right)
        self.rot = np.vstack([right, np.cross(right, fwd), fwd])
        """Rows: right, up, forward (world -> camera)."""
        self.f_px = (self.height / 2) / math.tan(math.radians(cam.fov_deg) / 2)
        self.c = np.array([(self.width - 1) / 2, (self.height - 1) / 2])

    def camera(self, p: np.ndarray) -> np.ndarray:
        return (np.asarray(p, dtype=np.float64) - self.eye) @ self.rot.T

    def pixels(self, pc: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) with z > 0 -> pixel coordinates (N, 2) as floats."""
        z = pc[:, 2:3]
        uv = self.c + self.f_px * np.column_stack([pc[:, 0], -pc[:, 1]]) / z
        return np.clip(uv, -1e5, 1e5)

    def fixed(self, pc: np.ndarray) -> np.ndarray:
        """Pixel coordinates in OpenCV's fixed point (``SHIFT`` bits), int32."""
        return np.round(self.pixels(pc) * (1 << SHIFT)).astype(np.int32)


def _grid_lines(view: Pinhole, img: np.ndarray, half_m: float = 1.0) -> None:
    """The UI's floor: 2 m square, 5 cm cells, 25 cm sections (bigger: 25 cm / 1 m), clipped at the near plane."""
    corners = np.array([[-half_m, -half_m, 0], [half_m, -half_m, 0], [half_m, half_m, 0], [-half_m, half_m, 0]])
    _fill_clipped(view, img, corners, FLOOR_RGB)
    cell, every = (0.05, 0.25) if half_m <= 1.0 else (0.25, 1.0)  # a big floor: coarser lines
    ticks = np.round(np.arange(-half_m, half_m + 1e-9, cell), 4)
    for section in (False, True):
        for t in ticks:
            if (abs(t / every - round(t / every)) < 1e-6) != section:
                continue
            for a, b in (((t, -half_m, 0), (t, half_m, 0)), ((-half_m, t, 0), (half_m, t, 0))):
                seg = _clip_segment(view.camera(np.array([a, b])))
                if seg is not None:
                    p = view.fixed(seg)
                    cv2.line(img, tuple(p[0]), tuple(p[1]), SECTION_RGB if section else GRID_RGB, 1, cv2.LINE_AA, SHIFT)


def _clip_segment(pc: np.ndarray) -> np.ndarray | None:
    a, b = pc
    if a[2] < NEAR_M and b[2] < NEAR_M:
        return None
    if a[2] < NEAR_M or b[2] < NEAR_M:
        s = (NEAR_M - a[2]) / (b[2] - a[2])
        cut = a + s * (b - a)
        a, b = (cut, b) if a[2] < NEAR_M else (a, cut)
    return np.array([a, b])


def _fill_clipped(view: Pinhole, img: np.ndarray, poly_world: np.ndarray, rgb) -> None:
    """Fill a convex world polygon, clipped against the near plane (Sutherland-Hodgman, one plane)."""
    pc = view.camera(poly_world)
    out = []
    for i in range(len(pc)):
        a, b = pc[i], pc[(i + 1) % len(pc)]
        if a[2] >= NEAR_M:
            out.append(a)
        if (a[2] >= NEAR_M) != (b[2] >= NEAR_M):
            out.append(a + (NEAR_M - a[2]) / (b[2] - a[2]) * (b - a))
    if len(out) >= 3:
        cv2.fillConvexPoly(img, view.fixed(np.array(out)), rgb, cv2.LINE_AA, SHIFT)


class SceneRenderer:
    """Renders the arms ``arms`` of ``rig`` (all placed as in the UI) as seen by camera ``cam``."""

    def __init__(
        self, rig: RigConfig, cam: CameraConfig, arms: list[str], placements: dict[str, Placement] | None = None
    ) -> None:
        urdfs = {a: load_urdf(rig.resolve(c.urdf)) for a, c in rig.arms.items() if c.urdf is not None}
        place = default_placements(rig, urdfs)
        place.update(placements or {})
        self.placements = place
        self.view = Pinhole(cam)
        self.arms = {a: ArmModel(rig, a, urdfs[a], place[a]) for a in arms}
        light = self.view.eye - np.asarray(cam.target_m, dtype=np.float64)
        light = 0.8 * light / max(float(np.linalg.norm(light)), 1e-9) + np.array([0.0, 0.0, 0.6])  # over the camera
        self.light = light / np.linalg.norm(light)
        self.background = np.empty((cam.height_px, cam.width_px, 3), dtype=np.uint8)
        self.background[:] = BACKGROUND_RGB
        # The UI's 2 m floor, grown (in whole sections) until it is under every arm.
        reach = max((_reach_m(u) for u in urdfs.values()), default=0.1)
        far = max((max(abs(p.xyz_m[0]), abs(p.xyz_m[1])) + reach for p in place.values()), default=0.0)
        _grid_lines(self.view, self.background, half_m=max(1.0, math.ceil(far / 0.25) * 0.25 + 0.25))
        self.obstacles: list[tuple[float, np.ndarray | tuple, float]] = []
        """(depth, polygon in fixed point or (centre, radius) of a disc, alpha) per obstacle face, static."""
        for a in arms:
            self._add_obstacles(rig, a, urdfs[a], self.arms[a].base)

    # -- obstacles (static: projected once) --------------------------------------------------
    def _add_obstacles(self, rig: RigConfig, name: str, urdf: yourdfpy.URDF, base: np.ndarray) -> None:
        sim = rig.arm(name).sim
        boxes: list[tuple[np.ndarray, np.ndarray, tuple, float]] = []  # (rotation, centre, size, alpha)
        if sim.world == "single_link":
            for pos, wxyz, dims in _single_link_walls(rig, name, urdf):
                boxes.append((_quat_matrix(wxyz), np.asarray(pos), dims, OBSTACLE_ALPHA))
        for obs in sim.urdf_arm.obstacles if sim.world == "urdf_arm" and sim.urdf_arm is not None else []:
            if obs.kind == "box":
                boxes.append(
                    (np.eye(3), np.asarray(obs.center_m), tuple(2 * h for h in obs.half_extents_m), OBSTACLE_ALPHA)
                )
            elif obs.kind == "plane":
                n = obs.unit_normal
                boxes.append((_frame_with_z(n), np.asarray(obs.point_m) - 0.002 * n, (0.4, 0.4, 0.004), PLANE_ALPHA))
            elif obs.kind == "sphere":
                c = self.view.camera((base[:3, :3] @ np.asarray(obs.center_m) + base[:3, 3])[None])[0]
                if c[2] > NEAR_M + obs.radius_m:
                    r_px = self.view.f_px * obs.radius_m / c[2]
                    self.obstacles.append((float(c[2]), (self.view.pixels(c[None])[0], r_px), OBSTACLE_ALPHA))
        for rot, centre, size, alpha in boxes:
            v, faces, normals = _box(size)
            world = (v @ rot.T + centre) @ base[:3, :3].T + base[:3, 3]
            nw = normals @ rot.T @ base[:3, :3].T
            pc = self.view.camera(world)
            for face, n in zip(faces, nw):
                cen = world[face].mean(axis=0)
                if n @ (cen - self.view.eye) >= 0 or (pc[face, 2] < NEAR_M).any():
                    continue
                self.obstacles.append((float(pc[face, 2].mean()), self.view.fixed(pc[face]), alpha))

    # -- per frame ----------------------------------------------------------------------------
    def render(self, q_by_arm: dict[str, np.ndarray]) -> np.ndarray:
        """The image (H, W, 3) uint8 RGB with each arm at ``q_by_arm[arm]`` (bus order, rad)."""
        img = self.background.copy()
        depths, polys, colours = [], [], []
        for name, arm in self.arms.items():
            q = q_by_arm.get(name)
            if q is None or not len(arm.faces):
                continue
            v, n, cen = arm.solids_world(np.asarray(q, dtype=np.float64))
            visible = np.einsum("fi,fi->f", n, cen - self.view.eye) < 0
            pc = self.view.camera(v)
            ok = pc[:, 2] >= NEAR_M
            px = self.view.fixed(np.where(ok[:, None], pc, 1.0))
            depth = self.view.camera(cen)[:, 2]
            shade = AMBIENT + (1 - AMBIENT) * np.clip(n @ self.light, 0.0, 1.0)
            rgb = (shade[:, None] * arm.rgb).round().astype(int).tolist()
            for i in np.flatnonzero(visible):
                face = arm.faces[i]
                if ok[face].all():
                    depths.append(depth[i])
                    polys.append(px[face])
                    colours.append(rgb[i])
        n_arm = len(depths)
        depths += [d for d, _, _ in self.obstacles]
        for i in np.argsort(-np.asarray(depths), kind="stable"):
            if i < n_arm:
                cv2.fillConvexPoly(img, polys[i], colours[i], cv2.LINE_8, SHIFT)
            else:
                _, shape, alpha = self.obstacles[i - n_arm]
                _blend(img, shape, alpha)
        return img

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) and depths (N,) of world points."""
        pc = self.view.camera(np.atleast_2d(points_world))
        return self.view.pixels(np.where(pc[:, 2:3] > 1e-9, pc, 1e-9)), pc[:, 2]


OBSTACLE_COLOUR = tuple(round(255 * c) for c in OBSTACLE_RGB)
"""Obstacles in the image (RGB, 0..255), blended at OBSTACLE_ALPHA over what is behind."""


def _blend(img: np.ndarray, shape, alpha: float) -> None:
    """Draw a polygon (fixed point) or a disc ((centre px, radius px)) in the obstacle colour at ``alpha``."""
    h, w = img.shape[:2]
    if isinstance(shape, tuple):
        (cx, cy), r = shape
        x0, y0, x1, y1 = int(cx - r) - 1, int(cy - r) - 1, int(cx + r) + 2, int(cy + r) + 2
    else:
        lo, hi = shape.min(axis=0) >> SHIFT, (shape.max(axis=0) >> SHIFT) + 2
        x0, y0, x1, y1 = int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1])
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)
    if x0 >= x1 or y0 >= y1:
        return
    roi = img[y0:y1, x0:x1]
    layer = roi.copy()
    if isinstance(shape, tuple):
        (cx, cy), r = shape
        centre = (round((cx - x0) * (1 << SHIFT)), round((cy - y0) * (1 << SHIFT)))
        cv2.circle(layer, centre, round(r * (1 << SHIFT)), OBSTACLE_COLOUR, -1, cv2.LINE_8, SHIFT)
    else:
        cv2.fillConvexPoly(
            layer, shape - np.array([x0 << SHIFT, y0 << SHIFT], dtype=np.int32), OBSTACLE_COLOUR, cv2.LINE_8, SHIFT
        )
    roi[:] = cv2.addWeighted(layer, alpha, roi, 1 - alpha, 0)


def _quat_matrix(wxyz) -> np.ndarray:
    w, x, y, z = (float(c) for c in wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
