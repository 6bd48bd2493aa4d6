"""Why the rig refuses a control, said next to the control (server/ui/controls.py shows it).

A control the rig does not follow snaps back at the next sync (the widgets show what is in
force). Without a word that looks like a broken page, so each control that can be refused gets a
small note under it, from what the UI knows:

- an arm's torque box: a faulted arm takes no torque-on until an operator's Recover, and an arm
  whose states stopped coming (or never came) takes no request at all;
- the mode, feedforward and scales: with no coordinator answering, nothing sets them.
"""

from __future__ import annotations

import html

from server.ui.fault_text import WARN, ArmFacts, summary


def torque_note(facts: ArmFacts) -> str:
    """Why an arm's torque box may not hold what the operator ticks; empty when nothing stops it."""
    arm = facts.name
    if facts.condition == "faulted":
        why = summary(facts.fault, 70) if facts.fault else "a hardware error"
        return f"torque on is refused while {arm} is faulted ({why}): press Recover faulted arms first"
    if facts.condition in ("lost", "stale"):
        return f"{arm} sends no fresh state: a torque request reaches no agent"
    if facts.condition == "waiting":
        return f"no state from {arm} yet: a torque request reaches no agent"
    return ""


def settings_note(coordinator_answers: bool) -> str:
    """Why the mode, feedforward and scales may not take; empty while the coordinator answers."""
    if coordinator_answers:
        return ""
    return "no coordinator answers: the mode, feedforward and scales chosen here are not in force"


def note_html(text: str) -> str:
    """A note under a control: small, amber, wrapped at word boundaries."""
    return (
        f'<div class="igbt-refusal" role="status" style="color:{WARN};font-size:0.8em;'
        f'overflow-wrap:break-word;margin:-4px 0 4px 0">&#9888; {html.escape(text)}</div>'
    )
