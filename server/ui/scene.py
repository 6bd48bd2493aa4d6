"""The 3D view: every arm of the rig from its URDF, posed from its live state, with its world.

Each arm is a :class:`viser.extras.ViserUrdf` under ``/arms/<arm>`` (a frame placed
per :class:`Placement`), tinted by role: leaders blue, followers orange. A
follower also gets a faint ghost posed at the goal its agent wrote
(``ArmState.goal_position_rad``), so the gap between commanded and reached pose
is visible in contact. The emulated world's obstacles are drawn from each arm's
``sim`` config: the single-link world's obstacle angle as a red wall, a
``urdf_arm`` world's planes, spheres and boxes as red translucent shapes.

Arms stand where their config's ``base`` says; the others :func:`default_placements` puts in
a row (leader beside its follower); ``igbt ui --place`` overrides both.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import viser
import viser.transforms as vtf
import yourdfpy
from viser.extras import ViserUrdf

from agents.config import ArmConfig, RigConfig
from server.ui.placement import Placement

LEADER_RGB = (0.23, 0.47, 0.90)
"""Leader arms: blue."""
FOLLOWER_RGB = (0.96, 0.55, 0.16)
"""Follower arms: orange."""
GHOST_OPACITY = 0.22
OBSTACLE_RGB = (0.86, 0.16, 0.16)


def role_rgb(arm: ArmConfig) -> tuple[float, float, float]:
    return LEADER_RGB if arm.role == "leader" else FOLLOWER_RGB


def load_urdf(path: str) -> yourdfpy.URDF:
    return yourdfpy.URDF.load(
        path, build_scene_graph=True, load_meshes=True, build_collision_scene_graph=False, load_collision_meshes=False
    )


def _reach_m(urdf: yourdfpy.URDF) -> float:
    bounds = urdf.scene.bounds if urdf.scene is not None else None
    if bounds is None:
        return 0.1
    return float(max(np.abs(bounds[:, :2]).max(), 0.05))


def default_placements(rig: RigConfig, urdfs: dict[str, yourdfpy.URDF]) -> dict[str, Placement]:
    """Each arm where its config's ``base`` puts it; the others in a row along +y in pair order
    (leader, then its follower), spaced by their size.

    Seen from the default camera (in front, +x) the leader is on the left of its follower.
    """
    order = [a for p in rig.pairs for a in (p.leader, p.follower)]
    order += [a for a in rig.arms if a not in order]
    order = [a for a in order if a in urdfs]
    spacing = 2.4 * max((_reach_m(u) for u in urdfs.values()), default=0.1)
    row = [a for a in order if rig.arm(a).base is None]
    mid = (len(row) - 1) / 2
    out = {a: Placement(xyz_m=(0.0, (i - mid) * spacing, 0.0)) for i, a in enumerate(row)}
    for a in order:
        base = rig.arm(a).base
        if base is not None:  # the config says where this arm stands
            out[a] = Placement(xyz_m=base.xyz_m, yaw_deg=base.yaw_deg)
    return out


class ArmView:
    """One arm (and for a follower, its ghost) in the scene; :meth:`pose` moves it."""

    def __init__(self, server: viser.ViserServer, rig: RigConfig, name: str, placement: Placement) -> None:
        arm = rig.arm(name)
        if arm.urdf is None:
            raise ValueError(f"arm {name!r} has no URDF to show")
        self.name = name
        self.arm = arm
        path = rig.resolve(arm.urdf)
        self.root = f"/arms/{name}"
        self.frame = server.scene.add_frame(self.root, show_axes=False, position=placement.xyz_m, wxyz=placement.wxyz)
        self.urdf = load_urdf(path)
        self.view = ViserUrdf(server, self.urdf, root_node_name=self.root, mesh_color_override=role_rgb(arm))
        names = list(self.view.get_actuated_joint_names())
        self.index = [names.index(j) if j in names else -1 for j in arm.joint_names]
        self.cfg = np.zeros(len(names))
        self.ghost = None
        if arm.role == "follower":
            server.scene.add_frame(f"{self.root}/ghost", show_axes=False)
            self.ghost = ViserUrdf(
                server,
                load_urdf(path),
                root_node_name=f"{self.root}/ghost",
                mesh_color_override=(*role_rgb(arm), GHOST_OPACITY),
            )
        self._last_q: tuple | None = None
        self._last_goal: tuple | None = None
        top = float(self.urdf.scene.bounds[1, 2]) if self.urdf.scene is not None else 0.1
        text = name if name == arm.role else f"{name} ({arm.role})"
        server.scene.add_label(f"{self.root}/label", text, position=(0.0, 0.0, top + 0.04))
        self.top_m = top
        add_obstacles(server, rig, name, self.urdf, self.root)

    def _cfg(self, q_rad) -> np.ndarray:
        cfg = self.cfg.copy()
        for k, i in enumerate(self.index):
            if i >= 0:
                cfg[i] = q_rad[k]
        return cfg

    def pose(self, q_rad, goal_rad=None, threshold_rad: float = 0.0) -> bool:
        """Pose the arm at ``q_rad`` (bus order) and its ghost at ``goal_rad``; False if unchanged.

        A pose whose joints all moved at most ``threshold_rad`` from the one last sent is not sent
        (0: any change of 0.1 mrad or more is): a still arm costs the page no frame.
        """
        changed = False
        q = tuple(round(float(v), 4) for v in q_rad)
        if _moved(q, self._last_q, threshold_rad):
            self.view.update_cfg(self._cfg(q_rad))
            self._last_q = q
            changed = True
        if self.ghost is not None and goal_rad is not None:
            g = tuple(round(float(v), 4) for v in goal_rad)
            if _moved(g, self._last_goal, threshold_rad):
                self.ghost.update_cfg(self._cfg(goal_rad))
                self._last_goal = g
                changed = True
        return changed


def _moved(q: tuple, last: tuple | None, threshold_rad: float) -> bool:
    if last is None or len(q) != len(last):
        return True
    if threshold_rad <= 0.0:
        return q != last
    return max((abs(a - b) for a, b in zip(q, last)), default=0.0) > threshold_rad


def _single_link_walls(rig: RigConfig, name: str, urdf: yourdfpy.URDF) -> list[tuple[np.ndarray, np.ndarray, tuple]]:
    """(position, wxyz, dimensions) of a wall per joint at the single-link obstacle angle.

    The link is taken to point along its child frame's x axis (as in the shipped
    xm430_link.urdf); the wall stands just beyond the obstacle angle on its side.
    """
    arm = rig.arm(name)
    sl = arm.sim.single_link
    if sl.obstacle_rad is None:
        return []
    out = []
    side = 1.0 if sl.obstacle_side == "upper" else -1.0
    for jname in arm.joint_names:
        joint = urdf.joint_map.get(jname)
        if joint is None:
            continue
        cfg = {jname: float(sl.obstacle_rad)}
        urdf.update_cfg(cfg)
        t = urdf.get_transform(joint.child, urdf.base_link)
        # Reach: the farthest frame below the joint's child at this pose.
        reach = 0.05
        for link in urdf.link_map:
            tl = urdf.get_transform(link, urdf.base_link)
            if link != joint.child and _is_below(urdf, link, joint.child):
                reach = max(reach, float(np.linalg.norm(tl[:3, 3] - t[:3, 3])))
        axis = t[:3, :3] @ (np.asarray(joint.axis, dtype=float) if joint.axis is not None else np.array([0, 0, 1.0]))
        d = t[:3, :3] @ np.array([1.0, 0.0, 0.0])
        tangent = np.cross(axis, d)
        rot = np.column_stack([d, tangent, axis])
        center = t[:3, 3] + 0.6 * reach * d + side * 0.014 * tangent
        out.append((center, vtf.SO3.from_matrix(rot).wxyz, (0.9 * reach, 0.004, 0.04)))
    urdf.update_cfg(np.zeros(len(urdf.actuated_joint_names)))
    return out


def _is_below(urdf: yourdfpy.URDF, link: str, ancestor: str) -> bool:
    parents = {j.child: j.parent for j in urdf.joint_map.values()}
    while link in parents:
        link = parents[link]
        if link == ancestor:
            return True
    return False


def add_obstacles(server: viser.ViserServer, rig: RigConfig, name: str, urdf: yourdfpy.URDF, root: str) -> int:
    """Draw the obstacles of ``name``'s emulated world under ``root``; how many were drawn."""
    sim = rig.arm(name).sim
    count = 0
    if sim.world == "single_link":
        for k, (pos, wxyz, dims) in enumerate(_single_link_walls(rig, name, urdf)):
            server.scene.add_box(
                f"{root}/obstacles/wall{k}", color=OBSTACLE_RGB, dimensions=dims, position=pos, wxyz=wxyz, opacity=0.7
            )
            count += 1
        return count
    for k, obs in enumerate(sim.urdf_arm.obstacles if sim.urdf_arm is not None else []):
        node = f"{root}/obstacles/{obs.name or obs.kind}{k}"
        if obs.kind == "sphere":
            server.scene.add_icosphere(
                node, radius=obs.radius_m, color=OBSTACLE_RGB, opacity=0.5, position=obs.center_m
            )
        elif obs.kind == "box":
            hx, hy, hz = obs.half_extents_m
            server.scene.add_box(
                node,
                color=OBSTACLE_RGB,
                opacity=0.5,
                position=obs.center_m,
                dimensions=(2 * hx, 2 * hy, 2 * hz),
            )
        elif obs.kind == "plane":
            n = obs.unit_normal
            rot = vtf.SO3.from_matrix(_frame_with_z(n))
            # A thin 40 cm slab whose top face is the plane.
            server.scene.add_box(
                node,
                color=OBSTACLE_RGB,
                opacity=0.25,
                dimensions=(0.4, 0.4, 0.004),
                position=np.asarray(obs.point_m) - 0.002 * n,
                wxyz=rot.wxyz,
            )
        else:  # joint_stop: no geometry of its own; a label at the base says where it blocks
            server.scene.add_label(
                node, f"stop: {obs.joint} {obs.side} {obs.angle_rad:+.2f} rad", position=(0.0, 0.0, -0.02 - 0.02 * k)
            )
        count += 1
    return count


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


class RigScene:
    """All arms of a rig that have a URDF; :meth:`update` poses them from the telemetry."""

    def __init__(
        self,
        server: viser.ViserServer,
        rig: RigConfig,
        placements: dict[str, Placement] | None = None,
        pose_threshold_rad: float = 0.0,
    ) -> None:
        self.server = server
        self.pose_threshold_rad = pose_threshold_rad
        """A joint must move more than this for the arm's pose to be sent again (0: any change)."""
        with_urdf = {a: rig.resolve(c.urdf) for a, c in rig.arms.items() if c.urdf is not None}
        sizes = {a: load_urdf(p) for a, p in with_urdf.items()}
        place = default_placements(rig, sizes)
        place.update(placements or {})
        self.placements = place
        server.scene.set_up_direction("+z")
        server.scene.add_grid(
            "/ground",
            width=2.0,
            height=2.0,
            cell_size=0.05,
            section_size=0.25,
            plane_color=(245, 246, 248),
            plane_opacity=0.6,
            position=(0.0, 0.0, -0.001),
        )
        self.arms = {a: ArmView(server, rig, a, place[a]) for a in with_urdf}
        self._frame_camera(sizes)
        self.missing = sorted(set(rig.arms) - set(with_urdf))
        """Arms without a URDF: not drawn (the status panel still lists them)."""
        self.updates = 0
        self.sent = 0
        """Arm poses sent to the page so far (an arm and its ghost count once)."""

    def _frame_camera(self, urdfs: dict[str, yourdfpy.URDF]) -> None:
        """Look at all arms from the front right, far enough to see them all."""
        if not self.arms:
            return
        xyz = np.array([self.placements[a].xyz_m for a in self.arms])
        reach = max(_reach_m(u) for u in urdfs.values())
        top = max(v.top_m for v in self.arms.values())
        center = xyz.mean(axis=0) + np.array([0.0, 0.0, 0.35 * top])
        extent = max(float(np.ptp(xyz[:, 1])) + 2 * reach, float(np.ptp(xyz[:, 0])) + 2 * reach, 2 * top)
        cam = self.server.initial_camera
        cam.look_at = center
        cam.position = center + extent * np.array([0.9, -0.35, 0.5])
        cam.up = (0.0, 0.0, 1.0)

    def update(self, states: dict) -> int:
        """Pose every arm from ``states`` (arm -> ArmState); how many arms changed."""
        changed = 0
        with self.server.atomic():  # one batch per tick: the page applies all arms in one frame
            for name, view in self.arms.items():
                st = states.get(name)
                if st is not None and view.pose(st.q_rad, st.goal_position_rad, self.pose_threshold_rad):
                    changed += 1
        self.updates += 1
        self.sent += changed
        return changed

    def placement_of(self, arm: str) -> Placement:
        return self.placements[arm]


def urdf_path(rig: RigConfig, arm: str) -> Path | None:
    cfg = rig.arm(arm)
    return Path(rig.resolve(cfg.urdf)) if cfg.urdf else None
