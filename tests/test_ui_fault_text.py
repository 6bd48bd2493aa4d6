"""server.ui.fault_text: one line per arm, details folded, no temporary path outside them, hints by bus kind."""

import re

import pytest

from server.ui import fault_text as ft
from server.ui.fault_text import ArmFacts

PTY = "/tmp/tmpabc123/leader.pty"
BUS_LOST = (
    f"BusCommunicationError: read Present Position on {PTY} failed after 3 attempt(s): There is no "
    f"status packet! from IDs [1, 2]. Check the motors are powered and daisy-chained, their IDs and "
    f"baud rate (`igbt scan --port {PTY}`), and the cable"
)


def _summary_line(page: str) -> str:
    """The text outside the folded part (the <summary>, or the whole line when nothing is folded)."""
    m = re.search(r"<summary[^>]*>(.*)</summary>", page, re.S)
    return m.group(1) if m else page


@pytest.mark.parametrize(
    ("kw", "expected"),
    [
        ({"has_state": False, "token_alive": True, "age_s": None, "fault": "", "stopped": False}, "waiting"),
        ({"has_state": True, "token_alive": True, "age_s": 0.1, "fault": "", "stopped": False}, "alive"),
        # an agent that lost its bus withdraws its token but keeps publishing: faulted, not lost
        ({"has_state": True, "token_alive": False, "age_s": 0.1, "fault": BUS_LOST, "stopped": False}, "faulted"),
        ({"has_state": True, "token_alive": False, "age_s": 5.0, "fault": BUS_LOST, "stopped": False}, "lost"),
        ({"has_state": True, "token_alive": True, "age_s": 5.0, "fault": "", "stopped": False}, "stale"),
        ({"has_state": True, "token_alive": True, "age_s": 0.1, "fault": "", "stopped": True}, "stopped"),
        ({"has_state": True, "token_alive": True, "age_s": 0.1, "fault": BUS_LOST, "stopped": True}, "faulted"),
    ],
)
def test_condition_keeps_faulted_apart_from_lost_and_stopped_apart_from_faults(kw, expected):
    assert ft.condition(**kw) == expected


@pytest.mark.parametrize(
    ("text", "hidden", "kept"),
    [
        (f"on {PTY} failed", PTY, "on the pty failed"),
        ("the port /dev/pts/7.", "/dev/pts/7", "the port the pty."),
        ("see /tmp/tmpabc/pty: gone", "/tmp/tmpabc", "see the pty: gone"),
        ("log in /var/tmp/x/run.log, then", "/var/tmp", "log in a temporary path, then"),
        ("(`igbt scan --port /tmp/q/a.pty`)", "/tmp/q", "(`igbt scan --port the pty`)"),
    ],
)
def test_scrub_paths_replaces_temporary_paths_and_keeps_the_punctuation(text, hidden, kept):
    out = ft.scrub_paths(text)
    assert hidden not in out and out == kept


def test_scrub_paths_keeps_real_ports():
    text = "read on /dev/ttyUSB0 and /dev/serial/by-id/usb-FTDI_FT1234-if00-port0 failed"
    assert ft.scrub_paths(text) == text


def test_summary_is_the_kind_and_first_sentence_without_the_path_or_the_hint():
    s = ft.summary(BUS_LOST)
    assert s.startswith("bus lost: read Present Position on the pty failed after 3 attempts")
    assert "IDs [1, 2]" in s
    assert "/tmp" not in s and "Check the motors" not in s and "igbt scan" not in s


def test_summary_says_when_the_bus_answers_again():
    s = ft.summary(BUS_LOST + " " + ft.RECOVER_SUFFIX)
    assert s.endswith("the bus answers again: press Recover") and ft.RECOVER_SUFFIX not in s


def test_a_very_long_message_is_cut_to_one_line():
    fault = "BusCommunicationError: " + "x" * 5000 + " on /dev/pts/3"
    s = ft.summary(fault)
    assert len(s) <= ft.SUMMARY_MAX_CHARS and s.endswith("…")
    page = ft.arm_html(ArmFacts("leader", "faulted", fault=fault))
    assert "\n" not in _summary_line(page) and len(_summary_line(page)) < 1000
    assert "x" * 5000 in page  # in full, folded


def test_html_in_a_message_is_escaped_everywhere():
    fault = 'MotorStatusError: <script>alert("x")</script> <img src=x onerror=alert(1)> on /tmp/t/p.pty'
    page = ft.arm_html(ArmFacts("<b>arm</b>", "faulted", fault=fault, hold_reason="<i>hold</i>", holding=True))
    assert "<script>" not in page and "<img" not in page and "<i>hold</i>" not in page and "<b>arm</b>" not in page
    assert "&lt;script&gt;" in page and "&lt;b&gt;arm&lt;/b&gt;" in page


def test_a_fault_is_said_once_on_its_line_and_in_full_only_in_the_details():
    facts = ArmFacts("leader", "faulted", tick_rate_hz=231.0, fault=BUS_LOST, holding=True, hold_reason=BUS_LOST)
    page = ft.arm_html(facts)
    line = _summary_line(page)
    assert page.startswith("<details") and page.count("<details") == 1
    assert "/tmp" not in line and "igbt scan" not in line  # the pty path only inside the details
    assert PTY in page  # the details keep the whole message, path included
    assert page.count("failed after 3 attempt") == 2  # the summary, and the message in full once
    assert "hold:" not in page  # the hold reason is the fault again: not repeated


def test_a_faulted_arm_shows_no_rate_from_before_its_fault():
    page = ft.arm_html(ArmFacts("leader", "faulted", tick_rate_hz=231.0, latency_ms=3.5, fault=BUS_LOST))
    assert "231" not in page and "3.50 ms" not in page and "rate &ndash;" in page
    live = ft.arm_html(ArmFacts("leader", "alive", tick_rate_hz=231.0, latency_ms=3.5))
    assert "231 Hz" in live and "latency 3.50 ms" in live and "<details" not in live


@pytest.mark.parametrize("cond", ["stale", "lost"])
def test_stale_and_lost_arms_blank_their_figures(cond):
    page = ft.arm_html(ArmFacts("follower", cond, tick_rate_hz=250.0, latency_ms=1.0, age_s=3.2))
    assert "250" not in page and "latency" not in page and f"follower</b> {ft._badge(cond, ft.COLOURS[cond])}" in page


def test_stop_is_the_operators_state_not_a_fault():
    page = ft.arm_html(ArmFacts("leader", "stopped", tick_rate_hz=250.0, holding=True, hold_reason="stop button"))
    assert ft.OPERATOR in page and ft.BAD not in page and "hold:" not in page and "held by STOP" in page
    text, colour = ft.pair_line_text("pair", "stopped", set())
    assert colour == ft.OPERATOR and "stopped by the operator" in text and "fault" not in text


def test_a_gated_off_pair_names_the_faulted_arm_without_repeating_its_fault():
    for reason in (f"leader: {BUS_LOST}", "leader lost (liveliness)"):
        text, colour = ft.pair_line_text("pair", reason, {"leader"})
        assert text == "pair gated off: leader faulted (see its line)" and colour == ft.BAD
    text, _ = ft.pair_line_text("pair", "follower state is 1200 ms old", {"leader"})
    assert text == "pair gated off: follower state is 1200 ms old"
    text, _ = ft.pair_line_text("pair", f"x on {PTY}", set())
    assert "/tmp" not in text


def test_hints_fit_the_bus_kind():
    emulated = ft.hint(BUS_LOST, emulated=True, port="/dev/ttyUSB0")
    real = ft.hint(BUS_LOST, emulated=False, port="/dev/ttyUSB0")
    assert "igbt emulate" in emulated and "igbt scan" not in emulated
    assert "igbt scan --port /dev/ttyUSB0" in real and "emulate" not in real
    again = ft.hint(BUS_LOST + " " + ft.RECOVER_SUFFIX, emulated=True, port="")
    assert "answers again" in again and "igbt emulate" not in again
    page = ft.arm_html(ArmFacts("leader", "faulted", fault=BUS_LOST, emulated=True, port="/dev/ttyUSB0"))
    assert "igbt emulate" in page and "igbt scan --port /dev/ttyUSB0" not in page


def test_mentions_pty_tells_an_emulated_bus_from_the_fault_text():
    assert ft.mentions_pty(BUS_LOST) and ft.mentions_pty("on /dev/pts/7 failed")
    assert not ft.mentions_pty("on /dev/ttyUSB0 failed") and not ft.mentions_pty("")


def test_hardware_errors_are_summarised_once_with_their_fixes_folded():
    fault = "joint 'joint1' (ID 1): overload: the load is too high; fix: reboot the motor"
    facts = ArmFacts(
        "follower", "faulted", fault=fault, hardware=[("joint1 (ID 1): overload", "reboot the motor after ...")]
    )
    page = ft.arm_html(facts)
    assert "hardware error: joint1 (ID 1): overload" in _summary_line(page)
    assert page.count("reboot the motor") == 1  # the decoded fix, not the agent's text again
    assert "Recover" in page


def test_torque_notes_say_why_the_arm_refuses_and_nothing_when_it_does_not():
    from server.ui import refusals

    note = refusals.torque_note(ArmFacts("leader", "faulted", fault=BUS_LOST))
    assert "torque on is refused while leader is faulted" in note and "Recover" in note and "/tmp" not in note
    assert len(note) < 200  # a note, not the whole message
    assert "no fresh state" in refusals.torque_note(ArmFacts("leader", "lost"))
    assert "no fresh state" in refusals.torque_note(ArmFacts("leader", "stale"))
    assert "no state from leader yet" in refusals.torque_note(ArmFacts("leader", "waiting"))
    assert refusals.torque_note(ArmFacts("leader", "alive")) == ""
    assert refusals.torque_note(ArmFacts("leader", "stopped")) == ""  # torque works under STOP
    assert refusals.settings_note(True) == "" and "no coordinator" in refusals.settings_note(False)
    page = refusals.note_html(refusals.torque_note(ArmFacts("<img src=x>", "faulted", fault="<b>x</b>")))
    assert "<img" not in page and "<b>x" not in page and "&lt;img src=x&gt;" in page
