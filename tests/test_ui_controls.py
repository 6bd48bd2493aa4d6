"""server.ui.controls against a real coordinator over real Zenoh (no agents needed for settings)."""

from pathlib import Path

import pytest
import viser
from rig_runner import free_tcp_port

from agents.config import load_rig
from agents.zenoh_session import ZenohConfig, open_session
from server.coordinator import Coordinator
from server.launcher import wait_for
from server.ui.controls import ControlPublisher, Controls
from server.ui.telemetry import Telemetry

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "xm430_pair.toml"


@pytest.fixture()
def setup():
    rig = load_rig(CONFIG)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    s_coord = open_session(ZenohConfig(mode="peer", listen=(ep,)))
    s_ui = open_session(ZenohConfig(mode="peer", connect=(ep,)))
    coord = Coordinator(rig, s_coord).start()
    server = viser.ViserServer(host="127.0.0.1", port=free_tcp_port(), verbose=False)
    tel = Telemetry(rig, s_ui)
    pub = ControlPublisher(rig, s_ui)
    controls = Controls(server, rig, pub, tel)
    assert wait_for(lambda: pub.settings(0.5) is not None, 10), "the coordinator does not answer"
    yield rig, coord, pub, controls
    pub.close()
    tel.close()
    server.stop()
    coord.close()
    s_ui.close()
    s_coord.close()


def test_mode_feedforward_and_scales_reach_the_coordinator(setup):
    _rig, _coord, pub, controls = setup
    controls.mode.value = "FRBT"  # what a browser's choice does (viser runs the same callbacks)
    assert wait_for(lambda: pub.settings().mode == "frbt", 5)
    controls.feedforward.value = False
    assert wait_for(lambda: pub.settings().feedforward is False, 5)
    controls.alpha["pair"][0].value = 1.5
    controls.beta["pair"][0].value = 2.0
    assert wait_for(lambda: pub.settings().pairs[0].alpha == [1.5] and pub.settings().pairs[0].beta == [2.0], 5), (
        pub.settings()
    )
    assert [m.mode for m in pub.sent if m.mode] == ["frbt"]


def test_stop_and_release_and_torque_requests(setup):
    _rig, _coord, pub, controls = setup
    controls.stop()
    assert wait_for(lambda: pub.settings().stopped, 5)
    controls.release()
    assert wait_for(lambda: not pub.settings().stopped, 5)
    controls.torque["follower"].value = False
    assert pub.sent[-1].torque == {"follower": False}


def test_sync_shows_the_coordinators_settings_without_sending(setup):
    _rig, _coord, pub, controls = setup
    pub.send(mode="spbt", alpha=[0.5])  # someone else (a script) changes the settings
    assert wait_for(lambda: pub.settings().mode == "spbt", 5)
    sent = len(pub.sent)
    controls.sync(pub.settings())
    assert controls.mode.value == "SPBT"
    assert controls.alpha["pair"][0].value == pytest.approx(0.5)
    assert len(pub.sent) == sent, "showing the settings sent a request back"


def test_recover_is_enabled_by_a_faulted_arm_and_asks_for_exactly_those_arms(setup):
    import time

    from agents import messages as wire

    rig, _coord, pub, controls = setup
    controls.sync(None)
    assert controls.recover_button.disabled
    controls.recover()
    assert not any(m.recover for m in pub.sent), "recover with no faulted arm sent a request"
    n = 1
    faulted = wire.ArmState(
        seq=5,
        stamp_ns=time.time_ns(),
        arm="follower",
        q_rad=[0.0],
        dq_rad_s=[0.0],
        current_a=[0.0],
        hardware_error=[32],
        servo=["position"],
        torque_on=[False],
        goal_position_rad=[0.0],
        goal_current_a=[0.0] * n,
        holding=True,
        fault="joint1 (ID 1): Overload",
    )
    pub.session.put(wire.key(rig.name, "follower", "state"), wire.encode(faulted))
    assert wait_for(lambda: controls.telemetry.state("follower") is not None, 5)
    controls.sync(None)
    assert not controls.recover_button.disabled
    controls.recover()
    assert pub.sent[-1].recover == ["follower"]


def test_a_refused_torque_box_says_why_next_to_it(setup):
    import time

    from agents import messages as wire

    rig, _coord, pub, controls = setup
    controls.sync(pub.settings())
    note = controls.torque_notes["follower"]
    assert note.visible and "no state from follower yet" in note.content
    assert not controls.settings_note.visible  # the coordinator answers
    fault = "BusCommunicationError: read Present Position on /tmp/tmpz9/follower.pty failed after 3 attempt(s)"
    faulted = wire.ArmState(
        seq=1,
        stamp_ns=time.time_ns(),
        arm="follower",
        q_rad=[0.0],
        dq_rad_s=[0.0],
        current_a=[0.0],
        hardware_error=[0],
        servo=["position"],
        torque_on=[False],
        goal_position_rad=[0.0],
        goal_current_a=[0.0],
        holding=True,
        hold_reason="fault",
        fault=fault,
    )
    key = wire.key(rig.name, "follower", "state")
    # published until seen, so the state is fresh when the controls look (no token: the agent withdrew it)
    assert wait_for(
        lambda: pub.session.put(key, wire.encode(faulted)) or controls.sync(None) or "faulted" in note.content, 5
    )
    assert note.visible and "torque on is refused while follower is faulted" in note.content
    assert "Recover" in note.content and "/tmp" not in note.content
    controls.torque["follower"].value = True  # the operator re-ticks: the request still goes out
    assert pub.sent[-1].torque == {"follower": True}
    assert wait_for(
        lambda: (
            pub.session.put(key, wire.encode(faulted)) or controls.sync(None) or not controls.torque["follower"].value
        ),
        5,
    )  # snapped back to what the arm reports, with the note saying why
    assert note.visible and "faulted" in note.content
    assert controls.settings_note.visible and "no coordinator answers" in controls.settings_note.content
    assert "faulted" not in controls.torque_notes["leader"].content


def test_take_over_and_hand_back_follow_the_policy_source(setup):
    """Issue 19 part 3: the UI's takeover button and hand-back, enabled by what the status says."""
    _rig, coord, pub, controls = setup
    take, back, note = (
        controls.take_over_button["pair"],
        controls.hand_back_button["pair"],
        controls.policy_note["pair"],
    )

    def synced(pred) -> bool:
        controls.sync(None)
        return pred()

    assert wait_for(lambda: synced(lambda: "teleop" in note.content), 10), note.content
    assert take.disabled and back.disabled  # nothing to take over from
    pub.send(pair="pair", source="policy")  # what igbt rollout or the plugin's drive=policy sends
    assert wait_for(lambda: synced(lambda: not take.disabled), 10), note.content
    assert back.disabled and "<b>policy</b> drives" in note.content
    controls.take_over("pair")
    assert wait_for(lambda: synced(lambda: not back.disabled), 10), note.content
    assert coord.pairs[0].intervention and coord.pairs[0].source == "teleop"
    assert "<b>operator</b> has taken over" in note.content and "takeover request" in note.content
    assert take.disabled  # in teleop during the intervention: nothing more to take over
    controls.hand_back("pair")
    assert wait_for(lambda: synced(lambda: back.disabled and "<b>policy</b>" in note.content), 10), note.content
    assert not coord.pairs[0].intervention and coord.pairs[0].source == "policy"
    assert [m.takeover for m in pub.sent if m.takeover] == [True]
