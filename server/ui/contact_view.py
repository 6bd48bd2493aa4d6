"""Contact you can see: the follower's tip force as an arrow, the leader's gate per joint.

Per pair, on the follower (docs/contact.md):

- an orange-red arrow at the gripper tip (``ee_link``) for the force the environment exerts on
  it, estimated from the follower's currents minus the gravity feedforward through its
  Jacobian (server/contact.py). It starts at the tip and points the way the contact pushes
  (out of the obstacle); :data:`ARROW_M_PER_N` metres per newton (2 cm/N), with a label giving the newtons.
  It is hidden below ``show_above_n`` (0.5 N).
- on an emulated follower, a thin green arrow for the emulator's true contact force
  (``SimWorldState.contact_force_n``), drawn the same way, so the two can be compared.

On the leader, a disc at each joint (its URDF joint origin) shows how far the IGBT gate
``|alpha (i_f - i_ff)|`` is open relative to that joint's full current limit: with ``s`` the square
root of the fraction, its radius is ``GATE_RADIUS_M (0.35 + 0.65 s)`` (3.5 cm when fully open; a
gate a tenth open gives 2 cm, sticking out of the link) and its colour goes from green to red. A
gate under 2 % of the limit hides the disc.

Rate: like the poses (server/ui/scene.py), an arrow is sent again only when an end moved more
than ``threshold_m`` (3 mm; a force change of 0.15 N at 2 cm/N), a disc only when its size or
colour step changed, all in one batch, from the scene loop (at most ``scene_rate_hz``).
"""

from __future__ import annotations

import numpy as np
import viser

from agents import messages as wire
from agents.config import RigConfig
from server.contact import ContactEstimator
from server.gravity import full_current_limit_a
from server.ui.scene import ArmView, RigScene

ARROW_M_PER_N = 0.02
"""Arrow length per newton of contact force, m/N."""
SHOW_ABOVE_N = 0.5
"""Forces below this are not drawn (the follower's static friction alone reads up to about 1 N on
openmanipulator_x, docs/contact.md)."""
ESTIMATE_RGB = (0.85, 0.12, 0.35)
TRUTH_RGB = (0.10, 0.65, 0.30)
GATE_RADIUS_M = 0.035
"""The leader's gate disc at a fully open gate (the joint's whole current limit)."""
GATE_MIN_SCALE = 0.35
"""The smallest disc shown, as a fraction of GATE_RADIUS_M (it must stick out of the link)."""
GATE_SHOW_ABOVE = 0.02
GATE_STEPS = 20
"""The disc changes in this many steps of size (and colour) from closed to fully open."""


def joint_node(view: ArmView, joint: str) -> str | None:
    """The scene node of a URDF joint's child frame (where ViserUrdf poses that joint)."""
    urdf = view.urdf
    j = urdf.joint_map.get(joint)
    if j is None or urdf.scene is None:
        return None
    graph = urdf.scene.graph
    frames, name = [], j.child
    while name != graph.base_frame:
        frames.append(name)
        name = graph.transforms.parents[name]
    return "/".join([f"{view.root}/visual", *frames[::-1]])


def _arrow_points(tip_m: np.ndarray, force_n: np.ndarray) -> np.ndarray:
    """(1, 2, 3): from tail to head, the tail at the tip, pointing along the force (away from
    what pushes, so that the arrow stays outside the obstacle)."""
    return np.array([[tip_m, tip_m + ARROW_M_PER_N * force_n]], dtype=np.float32)


_PLACEHOLDER = np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.01]]], dtype=np.float32)


class _Arrow:
    def __init__(self, server: viser.ViserServer, node: str, rgb: tuple[float, float, float], shaft_m: float) -> None:
        self.handle = server.scene.add_arrows(
            node,
            _PLACEHOLDER,  # not of zero length: the page cannot orient one
            colors=rgb,
            shaft_radius=shaft_m,
            head_radius=2.5 * shaft_m,
            head_length=0.015,
            visible=False,
        )
        self.label: viser.LabelHandle | None = None
        self._last: np.ndarray | None = None
        self._visible = False

    def show(self, tip_m: np.ndarray, force_n: np.ndarray | None, threshold_m: float) -> bool:
        """Point it at ``tip_m`` along ``force_n`` (None or below the limit: hide); True if sent."""
        shown = force_n is not None and float(np.linalg.norm(force_n)) >= SHOW_ABOVE_N
        if not shown:
            if self._visible:
                self.handle.visible = False
                if self.label is not None:
                    self.label.visible = False
                self._visible = False
                self._last = None
                return True
            return False
        assert force_n is not None
        points = _arrow_points(tip_m, force_n)
        if self._visible and self._last is not None and float(np.abs(points - self._last).max()) <= threshold_m:
            return False
        self.handle.points = points
        if self.label is not None:
            self.label.position = points[0, 1].astype(float)
            self.label.text = f"{np.linalg.norm(force_n):.1f} N"
        if not self._visible:
            self.handle.visible = True
            if self.label is not None:
                self.label.visible = True
        self._last, self._visible = points, True
        return True


class _GateDiscs:
    """The gate per joint on one leader."""

    def __init__(self, server: viser.ViserServer, view: ArmView, limit_a: np.ndarray) -> None:
        self.limit_a = np.where(limit_a > 0.0, limit_a, 1.0)
        self.discs: list[viser.IcosphereHandle | None] = []
        for joint in view.arm.joint_names:
            node = joint_node(view, joint)
            self.discs.append(
                None
                if node is None
                else server.scene.add_icosphere(
                    f"{node}/gate", radius=GATE_RADIUS_M, color=(0.2, 0.75, 0.3), opacity=0.55, visible=False
                )
            )
        self._steps = [0] * len(self.discs)

    def show(self, gate_a) -> int:
        """Size and colour each disc from ``gate_a`` (per joint); how many changed."""
        frac = np.clip(np.abs(np.asarray(gate_a, dtype=float)) / self.limit_a[: len(gate_a)], 0.0, 1.0)
        changed = 0
        for k, disc in enumerate(self.discs):
            if disc is None or k >= frac.size:
                continue
            step = 0 if frac[k] < GATE_SHOW_ABOVE else max(1, round(np.sqrt(frac[k]) * GATE_STEPS))
            if step == self._steps[k]:
                continue
            if step == 0:
                disc.visible = False
            else:
                s = step / GATE_STEPS
                disc.scale = GATE_MIN_SCALE + (1.0 - GATE_MIN_SCALE) * s
                disc.color = (int(255 * min(1.0, 2 * s)), int(255 * min(1.0, 2 * (1 - s))), 60)
                if self._steps[k] == 0:
                    disc.visible = True
            self._steps[k] = step
            changed += 1
        return changed

    @property
    def steps(self) -> list[int]:
        """Each disc's current step (0: hidden; GATE_STEPS: fully open)."""
        return list(self._steps)


class _PairContact:
    def __init__(self, server: viser.ViserServer, rig: RigConfig, pair, scene: RigScene) -> None:
        self.pair = pair
        foll = rig.arm(pair.follower)
        self.follower = scene.arms.get(pair.follower)
        self.estimator = None
        if self.follower is not None and foll.urdf is not None:
            self.estimator = ContactEstimator(
                rig.resolve(foll.urdf), foll.joint_names, [j.model for j in foll.bus.joints]
            )
            root = f"{self.follower.root}/contact"
            self.estimate = _Arrow(server, f"{root}/estimate", ESTIMATE_RGB, 0.0025)
            self.estimate.label = server.scene.add_label(f"{root}/estimate_label", "", visible=False)
            # Wider than the estimate: where the two agree, the green shows around the crimson.
            self.truth = _Arrow(server, f"{root}/truth", TRUTH_RGB, 0.005)
        lead = rig.arm(pair.leader)
        view = scene.arms.get(pair.leader)
        limit = full_current_limit_a([j.model for j in lead.bus.joints], [j.servos for j in lead.bus.joints])
        self.gates = _GateDiscs(server, view, limit) if view is not None else None
        self.force_n: np.ndarray | None = None
        """The newest estimate (N, the follower's base frame), None without data."""

    def update(self, states: dict, status: wire.CoordinatorStatus | None, worlds: dict, threshold_m: float) -> int:
        ps = next((p for p in status.pairs if p.name == self.pair.name), None) if status is not None else None
        changed = 0
        if self.gates is not None:
            changed += self.gates.show(ps.gate_a if ps is not None else [0.0] * len(self.gates.discs))
        if self.estimator is None:
            return changed
        fs = states.get(self.pair.follower)
        force = None
        if fs is not None and ps is not None and len(ps.feedforward_a) == len(fs.current_a):
            force = self.estimator.estimate_force(fs.q_rad, fs.current_a, ps.feedforward_a)
        self.force_n = force
        tip = self.estimator.position_m(fs.q_rad) if fs is not None else np.zeros(3)
        changed += self.estimate.show(tip, force, threshold_m)
        world = worlds.get(self.pair.follower)
        truth = None
        if world is not None and len(world.contact_force_n) == 3 and world.contact_frame == self.estimator.frame_name:
            truth = np.asarray(world.contact_force_n, dtype=float)
        changed += self.truth.show(tip, truth, threshold_m)
        return changed


class ContactView:
    """Every pair's contact arrow and gate discs; :meth:`update` from the scene loop."""

    def __init__(self, server: viser.ViserServer, rig: RigConfig, scene: RigScene, threshold_m: float = 0.003) -> None:
        self.server = server
        self.threshold_m = threshold_m
        self.pairs = {p.name: _PairContact(server, rig, p, scene) for p in rig.pairs}
        self.sent = 0
        """Arrow and disc changes sent to the page so far."""

    def update(self, states: dict, status: wire.CoordinatorStatus | None, worlds: dict) -> int:
        changed = 0
        with self.server.atomic():
            for pc in self.pairs.values():
                changed += pc.update(states, status, worlds, self.threshold_m)
        self.sent += changed
        return changed

    def force_n(self, pair: str) -> np.ndarray | None:
        return self.pairs[pair].force_n

    def gate_steps(self, pair: str) -> list[int]:
        gates = self.pairs[pair].gates
        return gates.steps if gates is not None else []
