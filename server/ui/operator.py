"""A virtual operator for emulated leaders: a drag handle on the end effector and torque sliders.

Only emulated buses listen to ``igbt/<rig>/<arm>/sim/operator``; the UI shows
these controls for a leader once its emulator publishes ``sim/world`` (that is
how it knows the arm is emulated).

Drag handle (leaders whose world is ``urdf_arm``): a transform gizmo at the end
effector. While it is dragged, the emulated operator pulls the end effector
towards it with a spring::

    F = min(|k (p_handle - p_ee)|, F_max) * direction,   k = SPRING_N_PER_M, F_max = MAX_FORCE_N

published as ``SimOperatorInput(frame=<ee frame>, force_n=F)``; the emulator
applies it through the Jacobian transpose (``UrdfArmWorld.set_operator_force``).
While dragging, the hand also damps each joint (the grip's ``damping_n_m_s_per_rad``,
evaluated in the emulator's physics): ``D_j = 2 zeta sqrt(k |J_j|^2 M_jj)``, the damping
that makes the spring, seen at joint j alone, damped with ratio ``zeta`` = HAND_DAMPING_RATIO
(``J_j`` the end effector's point Jacobian column, ``M_jj`` the URDF's inertia at that pose).
A spring sampled at the UI's rate has no damping of its own, and a hand does.
``p_ee`` is the forward kinematics (pinocchio, the leader's URDF) of the
emulator's true joint angles. On release the handle snaps back onto the end
effector and the force goes to zero, unless "keep pulling after release" is on.

Torque sliders: an external torque per joint (``SimOperatorInput.torque_n_m``),
for the single-joint pair or any joint. Both go in every message, since a new
input replaces the previous one.
"""

from __future__ import annotations

import threading

import numpy as np
import pinocchio as pin
import viser
import zenoh

from agents import delivery, rig_clock
from agents import messages as wire
from agents.config import RigConfig
from agents.sim.urdf_arm import load_model
from server.ui.inputs import PageInputs, position_problem
from server.ui.telemetry import Telemetry

SPRING_N_PER_M = 60.0
"""Virtual operator's stiffness: 1 cm between handle and end effector pulls with 0.6 N."""
MAX_FORCE_N = 15.0
"""Cap of the virtual operator's force (an XM430 arm cannot resist much more)."""
MAX_TORQUE_N_M = 0.5
"""Range of the torque sliders."""
HAND_DAMPING_RATIO = 0.7
"""Damping ratio of the drag spring per joint while dragging."""


class EndEffector:
    """Forward kinematics of one frame of an arm's URDF (the end effector by default)."""

    def __init__(self, urdf_path: str, joint_names: list[str], frame: str | None = None) -> None:
        self.model = load_model(urdf_path)
        self.data = self.model.createData()
        names = [self.model.names[j] for j in range(1, self.model.njoints)]
        self.index = [names.index(j) for j in joint_names]
        if frame is None:
            frame = "ee_link" if self.model.existFrame("ee_link") else self.model.frames[-1].name
        self.frame = frame
        self.fid = self.model.getFrameId(frame)

    def position(self, q_rad) -> np.ndarray:
        q = np.zeros(self.model.nq)
        q[self.index] = q_rad
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.fid].translation.copy()

    def hand_damping(self, q_rad, k_n_per_m: float = SPRING_N_PER_M, zeta: float = HAND_DAMPING_RATIO) -> np.ndarray:
        """Per joint (in the order of ``joint_names``): ``2 zeta sqrt(k |J_j|^2 M_jj)`` in N*m*s/rad."""
        q = np.zeros(self.model.nq)
        q[self.index] = q_rad
        jac = pin.computeFrameJacobian(self.model, self.data, q, self.fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[
            :3, self.index
        ]
        inertia = np.diag(pin.crba(self.model, self.data, q))[self.index]
        stiffness = k_n_per_m * np.sum(jac * jac, axis=0)  # N*m/rad seen at each joint
        return 2.0 * zeta * np.sqrt(stiffness * inertia)


def spring_force(
    handle_m: np.ndarray, ee_m: np.ndarray, k: float = SPRING_N_PER_M, max_n: float = MAX_FORCE_N
) -> np.ndarray:
    """``k (handle - ee)``, its magnitude capped at ``max_n``."""
    f = k * (np.asarray(handle_m, dtype=float) - np.asarray(ee_m, dtype=float))
    norm = float(np.linalg.norm(f))
    return f * (max_n / norm) if norm > max_n else f


class LeaderOperator:
    """Handle, spring line and torque sliders for one emulated leader."""

    def __init__(
        self,
        server: viser.ViserServer,
        rig: RigConfig,
        arm: str,
        session: zenoh.Session,
        telemetry: Telemetry,
        root: str | None,
        inputs: PageInputs | None = None,
    ) -> None:
        cfg = rig.arm(arm)
        self.inputs = inputs = inputs or PageInputs()
        self.rig, self.arm, self.telemetry = rig, arm, telemetry
        self.n = cfg.n_joints
        self._pub = delivery.sample_publisher(session, wire.key(rig.name, arm, "sim", "operator"))
        self._seq = 0
        self._lock = threading.Lock()
        self.dragging = False
        self.handle_m: np.ndarray | None = None
        self.force_n = np.zeros(3)
        self.damping_n_m_s_per_rad = np.zeros(self.n)
        """The hand's damping per joint while dragging (recomputed at every update)."""
        self._last_sent: tuple | None = None
        gui = server.gui
        self.folder = gui.add_folder(f"Virtual operator: {arm}", visible=False)
        with self.folder:
            self.note = gui.add_markdown(
                "Drag the blue handle at the end effector to pull it "
                f"(spring {SPRING_N_PER_M:g} N/m, at most {MAX_FORCE_N:g} N)."
            )
            self.latch = gui.add_checkbox("Keep pulling after release", False)
            self.force_text = gui.add_text("Force (N)", "0.0, 0.0, 0.0", disabled=True)
            self.torques = [
                gui.add_slider(
                    f"torque {j} (N·m)", min=-MAX_TORQUE_N_M, max=MAX_TORQUE_N_M, step=0.01, initial_value=0.0
                )
                for j in cfg.joint_names
            ]
            self.zero = gui.add_button("Let go (zero force and torques)")
        for s in self.torques:
            s.on_update(inputs.slider(s, lambda _: self.publish()))
        self.latch.on_update(inputs.checkbox(self.latch, lambda _: None))
        self.zero.on_click(inputs.button(self.zero, lambda _: self.let_go()))
        self.ee = None
        self.handle = self.spring = None
        if cfg.sim.world == "urdf_arm" and cfg.urdf is not None and root is not None:
            self.ee = EndEffector(rig.resolve(cfg.urdf), cfg.joint_names)
            handle = server.scene.add_transform_controls(
                f"{root}/operator_handle", scale=0.08, disable_rotations=True, depth_test=False, visible=False
            )
            handle.on_update(
                inputs.callback(f"{arm} drag handle", self._on_handle, lambda: position_problem(handle.position))
            )
            self.handle = handle
            self.spring = server.scene.add_line_segments(
                f"{root}/operator_spring",
                points=np.zeros((1, 2, 3)),
                colors=(40, 90, 220),
                thickness=3.0,
                thickness_units="screen",
                visible=False,
            )
        else:
            self.note.content = "Torque per joint on the emulated leader."
        self.visible = False

    # -- the gizmo ------------------------------------------------------------------------
    def _on_handle(self, event) -> None:
        phase = getattr(event, "phase", "update")
        self.drag_to(np.asarray(event.target.position, dtype=float), end=(phase == "end"))

    def drag_to(self, position_m: np.ndarray, end: bool = False) -> None:
        """What a drag does (also called by tests): pull towards ``position_m``; ``end`` = released."""
        with self._lock:
            self.handle_m = np.asarray(position_m, dtype=float)
            self.dragging = not end or self.latch.value
            if end and not self.latch.value:
                self.handle_m = None
        self.update()

    def let_go(self) -> None:
        with self._lock:
            self.dragging, self.handle_m = False, None
        for s in self.torques:
            s.value = 0.0  # type: ignore[misc]  # viser: the value setter is not next to its getter, mypy misses it
        self.update()

    # -- each UI frame ----------------------------------------------------------------------
    def update(self) -> None:
        """Show the controls once the arm is known to be emulated; recompute and send the force."""
        world = self.telemetry.world(self.arm)
        if world is None:
            return
        if not self.visible:
            self.folder.visible = True
            if self.handle is not None:
                self.handle.visible = True
            self.visible = True
        if self.ee is None or self.handle is None or self.spring is None:
            return  # no URDF end effector: the torque sliders only (all three are set together)
        ee = self.ee.position(world.q_rad)
        self.damping_n_m_s_per_rad = self.ee.hand_damping(world.q_rad)
        with self._lock:
            target = self.handle_m if self.dragging else None
        if target is None:
            self.force_n = np.zeros(3)
            if np.linalg.norm(np.asarray(self.handle.position) - ee) > 5e-4:
                self.handle.position = ee  # rest on the end effector
            if self.spring.visible:
                self.spring.visible = False
        else:
            self.force_n = spring_force(target, ee)
            self.spring.points = np.array([[ee, target]])
            self.spring.visible = True
        text = ", ".join(f"{v:.1f}" for v in self.force_n)
        if text != self.force_text.value:
            self.force_text.value = text  # type: ignore[misc]  # viser: the value setter is not next to its getter
        self.publish()

    def publish(self) -> None:
        """Send the force and the slider torques if they changed (or while dragging)."""
        torques = [float(s.value) for s in self.torques]
        force = [float(v) for v in self.force_n]
        now = (tuple(torques), tuple(round(v, 3) for v in force))
        if now == self._last_sent and not any(force):
            return
        self._last_sent = now
        damping = self.damping_n_m_s_per_rad.tolist() if any(force) else []
        with self._lock:
            self._seq += 1
            msg = wire.SimOperatorInput(
                seq=self._seq,
                stamp_ns=rig_clock.now_ns(),
                arm=self.arm,
                torque_n_m=torques,
                frame=self.ee.frame if self.ee else "",
                force_n=force,
                damping_n_m_s_per_rad=damping,
            )
        self._pub.put(wire.encode(msg))

    def close(self) -> None:
        """Leave the emulated arm untouched: zero input, then undeclare."""
        try:
            if self._last_sent is not None:
                self._seq += 1
                self._pub.put(
                    wire.encode(
                        wire.SimOperatorInput(
                            seq=self._seq, stamp_ns=rig_clock.now_ns(), arm=self.arm, torque_n_m=[0.0] * self.n
                        )
                    )
                )
            self._pub.undeclare()
        except zenoh.ZError:
            pass
