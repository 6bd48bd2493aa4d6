"""The status panel: who is alive, how fast each loop runs, latency, errors and rejections.

Everything comes from :class:`server.ui.telemetry.Telemetry`: liveliness tokens
``igbt/<rig>/alive/**`` (alive / lost per process), each agent's
``ArmState`` (achieved loop rate, bus errors, Hardware Error Status decoded per
joint with what to do, hold reason, latched fault, and on a leader the
end-to-end latency from the follower's bus read to the leader's bus write), and
the coordinator's ``CoordinatorStatus`` (command rate, gate-off reasons, faults,
rejected messages). The UI's own rejections are listed too.

Each arm gets one line (server/ui/fault_text.py): its condition (alive, stopped, faulted, stale,
lost), the figures that are still true, and a fault's summary, with the whole message, the
decoded hardware errors and a hint for its bus kind folded under it. A gate-off reason or fault
the arm's line already says is not repeated.
"""

from __future__ import annotations

import html

import viser

from agents.config import RigConfig
from agents.dynamixel import hardware_errors
from server.ui import fault_text
from server.ui.telemetry import Telemetry

OK, BAD, WARN = fault_text.OK, fault_text.BAD, fault_text.WARN
STALE_S = fault_text.STALE_S
"""A state older than this is shown as stale."""


def _badge(text: str, colour: str) -> str:
    return (
        f'<span style="background:{colour};color:white;border-radius:4px;padding:0 6px;'
        f'font-size:0.85em;white-space:nowrap">{html.escape(text)}</span>'
    )


def process_rows(rig: RigConfig, telemetry: Telemetry) -> list[tuple[str, bool]]:
    """(process name, alive) for the rig's processes and any other token seen."""
    alive = telemetry.alive()
    names = [*rig.arms, "coordinator", "ui"]
    names += sorted(n for n in alive if n not in names)
    return [(n, alive.get(n, False)) for n in names]


def arm_facts(rig: RigConfig, telemetry: Telemetry, arm: str, token_alive: bool) -> fault_text.ArmFacts:
    """What the panel shows about one arm, from its newest state, its token and the coordinator."""
    st = telemetry.state(arm)
    if st is None:
        return fault_text.ArmFacts(arm, "waiting")
    age = telemetry.state_age_s(arm)
    status = telemetry.status()
    stopped = (st.holding and st.hold_reason == fault_text.STOP_HOLD_REASON) or bool(status and status.stopped)
    cond = fault_text.condition(has_state=True, token_alive=token_alive, age_s=age, fault=st.fault, stopped=stopped)
    joints = rig.arm(arm).bus.joints
    hardware = [
        (f"{j.name} (ID {j.dxl_id}): {f.name}", f.fix)
        for j, value in zip(joints, st.hardware_error)
        for f in hardware_errors.faults(j.name, j.dxl_id, int(value))
    ]
    return fault_text.ArmFacts(
        arm,
        cond,
        tick_rate_hz=st.tick_rate_hz,
        latency_ms=st.latency_ns / 1e6 if st.latency_ns >= 0 else None,
        bus_errors=st.bus_errors,
        fault=st.fault,
        holding=st.holding,
        hold_reason=st.hold_reason,
        age_s=age,
        emulated=telemetry.world(arm) is not None or fault_text.mentions_pty(st.fault),
        port=rig.arm(arm).bus.port,
        hardware=hardware,
    )


def arm_lines(rig: RigConfig, telemetry: Telemetry, arm: str) -> list[str]:
    """One arm's line (HTML): condition, the figures still true, a fault folded under its summary."""
    return [fault_text.arm_html(arm_facts(rig, telemetry, arm, telemetry.alive().get(arm, False)))]


def processes_html(rig: RigConfig, telemetry: Telemetry) -> str:
    """The row of process badges: an arm by its condition (a faulted agent withdraws its token but
    still publishes: it is faulted, not lost), the others by their liveliness token."""
    out = []
    for n, up in process_rows(rig, telemetry):
        cond = arm_facts(rig, telemetry, n, up).condition if n in rig.arms else None
        if cond in ("faulted", "stale"):
            out.append(fault_text.condition_badge(n, cond))
        else:
            out.append(_badge(f"{n} {'alive' if up else 'lost'}", fault_text.OK if up else fault_text.BAD))
    return f"<div style='line-height:1.7'>{' '.join(out)}</div>"


def coordinator_html(rig: RigConfig, telemetry: Telemetry) -> str:
    """The coordinator's line, its gated-off pairs and faults (each said once), the rejections."""
    st = telemetry.status()
    out = []
    if st is None:
        out.append("<div><b>coordinator</b>: no status yet</div>")
    else:
        lat = ", ".join(f"{a} {ms:.2f} ms" for a, ms in sorted(st.latency_ms.items())) or "n/a"
        line = f"<b>coordinator</b> {st.rate_hz:.0f} cmd/s · {st.mode.upper()} · latency {lat}"
        if st.stopped:  # the operator's state: styled apart from the faults
            line += " " + _badge("STOPPED by the operator", fault_text.OPERATOR)
        out.append(f"<div>{line}</div>")
        faulted = {a for a in rig.arms if (s := telemetry.state(a)) is not None and s.fault}
        said = set()
        for p in st.pairs:
            if p.gated_off:
                text, colour = fault_text.pair_line_text(p.name, p.reason, faulted)
                out.append(f"<div>{_badge(text, colour)}</div>")
                said.add(f"{p.name}: {p.reason}")
        for f in st.faults:  # the gate-off reasons are there again: said above
            if f not in said:
                out.append(f"<div>{_badge('fault', fault_text.BAD)} {html.escape(fault_text.summary(f))}</div>")
        for w in st.warnings:  # the link panel has the figures behind them
            out.append(f"<div>{_badge('link', fault_text.WARN)} {html.escape(w)}</div>")
    rejected = {**(st.rejected if st is not None else {})}
    for k, v in telemetry.rejected().items():
        rejected[f"ui {k}"] = v
    if rejected:
        items = ", ".join(f"{html.escape(k)}: {v}" for k, v in sorted(rejected.items()))
        out.append(f"<div><b>rejected messages</b>: {items}</div>")
    else:
        out.append("<div><b>rejected messages</b>: none</div>")
    return "".join(out)


_WRAP = "<div style='font-size:0.85em'>{}</div>"


def status_html(rig: RigConfig, telemetry: Telemetry) -> str:
    """The whole panel as HTML."""
    arms = "".join(line for arm in rig.arms for line in arm_lines(rig, telemetry, arm))
    return _WRAP.format(processes_html(rig, telemetry) + arms + coordinator_html(rig, telemetry))


class StatusPanel:
    """HTML elements refreshed by :meth:`update`, each sent only when its text changed.

    Each arm has its own element: a rate changing on one arm does not redraw another arm's line,
    so fault details an operator unfolded stay open (a faulted arm's line has no changing figure).
    """

    def __init__(self, server: viser.ViserServer, rig: RigConfig, telemetry: Telemetry) -> None:
        self.rig, self.telemetry = rig, telemetry
        gui = server.gui
        self.head = gui.add_html(_WRAP.format(processes_html(rig, telemetry)))
        self.arms = {a: gui.add_html(_WRAP.format("".join(arm_lines(rig, telemetry, a)))) for a in rig.arms}
        self.html = gui.add_html(_WRAP.format(coordinator_html(rig, telemetry)))

    def update(self) -> None:
        texts = [(self.head, processes_html(self.rig, self.telemetry))]
        texts += [(h, "".join(arm_lines(self.rig, self.telemetry, a))) for a, h in self.arms.items()]
        texts.append((self.html, coordinator_html(self.rig, self.telemetry)))
        for handle, text in texts:
            text = _WRAP.format(text)
            if text != handle.content:
                handle.content = text
