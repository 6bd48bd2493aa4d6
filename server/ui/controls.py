"""The page's controls: every change is a ``ControlRequest`` put on ``igbt/<rig>/control``.

- STOP (always at the top of the panel): ``stop=True``; the agents obey it
  directly, so it works even without a coordinator. Release: ``stop=False``.
- Mode: SPBT / FRBT / IGBT, switched live.
- Per pair and joint: alpha (force scale) and beta (position scale).
- Gravity feedforward on/off; torque on/off per arm.
- Recover: ``recover=[arms with a latched fault]`` (reboot a motor with a hardware error, or
  re-arm a bus that answers again; Goal = Present before torque on). Disabled while no arm
  reports a fault.
- A control the rig refuses says why in a note under it (server/ui/refusals.py): a faulted
  arm's torque box, the settings while no coordinator answers.

The widgets show what is in force: :meth:`Controls.sync` reads the coordinator's
settings (a query on the same key) and the arms' states, and updates the widgets
without sending anything back (a thread-local flag mutes the callbacks, since
viser calls them when Python assigns a value too).
"""

from __future__ import annotations

import html
import threading

import msgspec
import viser
import zenoh

from agents import delivery, rig_clock
from agents import messages as wire
from agents.config import RigConfig
from server.ui import refusals
from server.ui.inputs import PageInputs
from server.ui.status import arm_facts
from server.ui.telemetry import Telemetry

MODES = {"IGBT": "igbt", "FRBT": "frbt", "SPBT": "spbt"}
"""Dropdown label -> wire mode name."""


class ControlPublisher:
    """Puts ``ControlRequest`` messages; the UI's own ``seq`` counter."""

    def __init__(self, rig: RigConfig, session: zenoh.Session) -> None:
        self.rig = rig
        self.session = session
        self.key = wire.key(rig.name, "control")
        self._pub = delivery.request_publisher(session, self.key)
        self._seq = 0
        self._lock = threading.Lock()
        self.sent: list[wire.ControlRequest] = []
        """Every request sent (the newest 100), for tests and the status panel."""

    def send(self, **fields) -> wire.ControlRequest:
        with self._lock:
            self._seq += 1
            msg = wire.ControlRequest(seq=self._seq, stamp_ns=rig_clock.now_ns(), **fields)
            self._pub.put(wire.encode(msg))
            self.sent = ([*self.sent, msg])[-100:]
        return msg

    def settings(self, timeout_s: float = 1.0) -> wire.ControlSettings | None:
        """The coordinator's settings, or None if it does not answer in time."""
        try:
            for reply in self.session.get(self.key, timeout=timeout_s):
                if reply.ok is not None:
                    return msgspec.msgpack.decode(reply.ok.payload.to_bytes(), type=wire.ControlSettings)
        except (zenoh.ZError, msgspec.DecodeError):
            return None
        return None

    def close(self) -> None:
        self._pub.undeclare()


class Controls:
    """Builds the widgets in the current GUI container and wires them to :class:`ControlPublisher`."""

    def __init__(
        self,
        server: viser.ViserServer,
        rig: RigConfig,
        publisher: ControlPublisher,
        telemetry: Telemetry,
        inputs: PageInputs | None = None,
    ) -> None:
        self.rig, self.pub, self.telemetry = rig, publisher, telemetry
        self.inputs = inputs = inputs or PageInputs()
        self._muted = threading.local()
        gui = server.gui
        self.mode = gui.add_dropdown(
            "Mode", tuple(MODES), initial_value=rig.coordinator.mode.upper(), hint="control law, switched live"
        )
        self.mode.on_update(inputs.dropdown(self.mode, lambda _: self._send(mode=MODES[self.mode.value])))
        self.settings_note = gui.add_html("", visible=False)
        """Under the mode: why the settings may not take (no coordinator answers)."""
        self.feedforward = gui.add_checkbox(
            "Gravity feedforward", True, hint="i_ff from the follower's URDF (pinocchio)"
        )
        self.feedforward.on_update(
            inputs.checkbox(self.feedforward, lambda _: self._send(feedforward=self.feedforward.value))
        )
        self.recover_button = gui.add_button(
            "Recover faulted arms",
            color="orange",
            icon=viser.Icon.REFRESH,
            hint="reboot motors with a hardware error / re-arm a bus that "
            "answers again (Goal = Present before torque on)",
            disabled=True,
        )
        self.recover_button.on_click(inputs.button(self.recover_button, lambda _: self.recover()))
        self.torque: dict[str, viser.GuiCheckboxHandle] = {}
        self.torque_notes: dict[str, viser.GuiHtmlHandle] = {}
        """Under each arm's torque box: why the arm refuses it (faulted, no fresh state)."""
        with gui.add_folder("Torque"):
            for arm in rig.arms:
                box = gui.add_checkbox(f"{arm} torque", True, hint="off: the motors go limp")
                box.on_update(inputs.checkbox(box, lambda _, arm=arm, box=box: self._send(torque={arm: box.value})))
                self.torque[arm] = box
                self.torque_notes[arm] = gui.add_html("", visible=False)
        self.take_over_button: dict[str, viser.GuiButtonHandle] = {}
        self.hand_back_button: dict[str, viser.GuiButtonHandle] = {}
        self.policy_note: dict[str, viser.GuiHtmlHandle] = {}
        """Per pair: what drives its follower (teleop, the policy, the operator after a takeover)."""
        with gui.add_folder("Policy", expand_by_default=False):
            for pair in rig.pairs:
                self.policy_note[pair.name] = gui.add_html(_policy_text(pair.name, None, len(rig.pairs)))
                many = len(rig.pairs) > 1
                take = self._pair_button(
                    gui,
                    f"Take over {pair.name}" if many else "Take over",
                    viser.Icon.HAND_STOP,
                    "the leader drives the follower under the law in force (an intervention)",
                    lambda p=pair.name: self.take_over(p),
                )
                back = self._pair_button(
                    gui,
                    f"Hand back {pair.name}" if many else "Hand back to the policy",
                    viser.Icon.PLAYER_PLAY,
                    "the policy drives the follower again, through the start-pose guard",
                    lambda p=pair.name: self.hand_back(p),
                )
                self.take_over_button[pair.name], self.hand_back_button[pair.name] = take, back
        self.alpha: dict[str, list] = {}
        self.beta: dict[str, list] = {}
        for pair in rig.pairs:
            names = rig.arm(pair.leader).joint_names
            label = "Scales" if len(rig.pairs) == 1 else f"Scales: {pair.name}"
            with gui.add_folder(label, expand_by_default=len(names) <= 2):
                a0 = pair.alpha or [1.0] * len(names)
                b0 = pair.beta or [1.0] * len(names)
                self.alpha[pair.name] = [
                    gui.add_slider(
                        f"alpha {j}",
                        min=0.0,
                        max=3.0,
                        step=0.05,
                        initial_value=a0[k],
                        hint="force scale: leader feels alpha x follower current",
                    )
                    for k, j in enumerate(names)
                ]
                self.beta[pair.name] = [
                    gui.add_slider(
                        f"beta {j}",
                        min=0.25,
                        max=3.0,
                        step=0.05,
                        initial_value=b0[k],
                        hint="position scale: follower = beta x leader",
                    )
                    for k, j in enumerate(names)
                ]
            for s in self.alpha[pair.name]:
                s.on_update(
                    inputs.slider(s, lambda _, p=pair.name: self._send(pair=p, alpha=[h.value for h in self.alpha[p]]))
                )
            for s in self.beta[pair.name]:
                s.on_update(
                    inputs.slider(s, lambda _, p=pair.name: self._send(pair=p, beta=[h.value for h in self.beta[p]]))
                )

    def _pair_button(self, gui, label: str, icon, hint: str, action) -> viser.GuiButtonHandle:
        """A button that starts disabled (:meth:`sync` enables it) and runs ``action()`` on a click."""
        button = gui.add_button(label, icon=icon, hint=hint, disabled=True)
        button.on_click(self.inputs.button(button, lambda _: action()))
        return button

    # -- sending ------------------------------------------------------------------------
    def _send(self, **fields) -> None:
        if getattr(self._muted, "on", False):
            return
        self.pub.send(**fields)

    def stop(self) -> None:
        self.pub.send(stop=True)

    def release(self) -> None:
        self.pub.send(stop=False)

    def take_over(self, pair: str) -> None:
        """The operator takes the policy-driven follower of ``pair`` over (ControlRequest.takeover)."""
        self.pub.send(pair=pair, takeover=True)

    def hand_back(self, pair: str) -> None:
        """The policy drives ``pair``'s follower again (ControlRequest.source = "policy")."""
        self.pub.send(pair=pair, source="policy")

    def faulted(self) -> list[str]:
        """Arms whose newest state reports a latched fault."""
        return [a for a in self.rig.arms if (st := self.telemetry.state(a)) is not None and st.fault]

    def recover(self) -> None:
        arms = self.faulted()
        if arms:
            self.pub.send(recover=arms)

    # -- showing what is in force ---------------------------------------------------------
    def _set(self, handle, value) -> None:
        self._muted.on = True
        try:
            if handle.value != value:
                handle.value = value
        finally:
            self._muted.on = False

    def sync(self, settings: wire.ControlSettings | None) -> None:
        """Show ``settings`` (a reply of the coordinator) and the arms' torque in the widgets."""
        if settings is not None:
            self._set(self.mode, settings.mode.upper())
            self._set(self.feedforward, settings.feedforward)
            for ps in settings.pairs:
                for handles, values in ((self.alpha.get(ps.name, []), ps.alpha), (self.beta.get(ps.name, []), ps.beta)):
                    if len(handles) == len(values):
                        for h, v in zip(handles, values):
                            self._set(h, float(min(max(v, h.min), h.max)))
        self._sync_policy()
        faulted = self.faulted()
        if self.recover_button.disabled != (not faulted):
            self.recover_button.disabled = not faulted
        for arm, box in self.torque.items():
            st = self.telemetry.state(arm)
            if st is not None:
                self._set(box, all(st.torque_on))
        self.show_refusals(settings is not None)

    def _sync_policy(self) -> None:
        """Take over only while a policy drives; hand back only after a takeover (the status says)."""
        status = self.telemetry.status()
        pairs = {p.name: p for p in status.pairs} if status is not None else {}
        for name, take in self.take_over_button.items():
            ps = pairs.get(name)
            policy = ps is not None and ps.source == "policy"
            intervening = ps is not None and ps.intervention
            if take.disabled != (not policy):
                take.disabled = not policy
            back = self.hand_back_button[name]
            if back.disabled != (not intervening):
                back.disabled = not intervening
            text = _policy_text(name, ps, len(self.rig.pairs))
            if self.policy_note[name].content != text:
                self.policy_note[name].content = text

    def show_refusals(self, coordinator_answers: bool) -> None:
        """Say, under each control the rig would refuse, why (only sent when the text changed)."""
        alive = self.telemetry.alive()
        notes = [(self.settings_note, refusals.settings_note(coordinator_answers))]
        for arm, note in self.torque_notes.items():
            notes.append((note, refusals.torque_note(arm_facts(self.rig, self.telemetry, arm, alive.get(arm, False)))))
        for handle, text in notes:
            content = refusals.note_html(text) if text else ""
            if handle.content != content:
                handle.content = content
            if handle.visible != bool(text):
                handle.visible = bool(text)


def _policy_text(pair: str, ps: wire.PairStatus | None, n_pairs: int) -> str:
    """One line: who drives ``pair``'s follower, and after a takeover how it came."""
    who = f"{html.escape(pair)}: " if n_pairs > 1 else ""
    if ps is None:
        return f"<small>{who}no status from the coordinator</small>"
    if ps.intervention:
        how = f" ({html.escape(ps.takeover)})" if ps.takeover else ""
        return f"<small>{who}<b>operator</b> has taken over from the policy{how}</small>"
    if ps.source == "policy":
        return f"<small>{who}<b>policy</b> drives the follower: {html.escape(ps.policy or 'starting')}</small>"
    return f"<small>{who}teleop: the leader drives the follower (start a policy with igbt rollout)</small>"
