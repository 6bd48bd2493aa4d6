"""Fault text for the status panel: one line per arm, details folded, no temporary paths outside them.

An agent's fault is a whole paragraph (``BusCommunicationError: read ... on /tmp/tmpabc/leader.pty
failed after 3 attempt(s): ... Check the motors ...``), and its hold reason is often the same
text again. The panel shows one line per arm instead: its condition (:func:`condition`), the
figures that are still true, and a short summary of the fault (:func:`summary`, with temporary
paths such as an emulator's pty replaced by :func:`scrub_paths`). The whole message, the decoded
hardware errors and a hint that fits the bus kind (:func:`hint`: an emulated bus is not fixed
with a screwdriver) are folded in an HTML ``<details>`` element under that line.

Pure functions of plain values: :mod:`server.ui.status` gathers them from the telemetry.
"""

from __future__ import annotations

import html
import re
import tempfile
from dataclasses import dataclass, field
from typing import Literal

Condition = Literal["waiting", "alive", "stopped", "faulted", "stale", "lost"]
"""What an arm is doing, as the panel says it (see :func:`condition`)."""

STALE_S = 1.0
"""A state older than this is stale: its figures are blanked."""
SUMMARY_MAX_CHARS = 110
"""The one-line summary of a fault is cut here (the details keep the whole text)."""
RECOVER_SUFFIX = "(the bus answers again: send recover to re-arm)"
"""What an agent appends to its fault once the lost bus answers again (agents/agent.py)."""

OK, BAD, WARN, OPERATOR, IDLE = "#2e9e5b", "#d64545", "#c98a00", "#3d6fb4", "#7a7a7a"
COLOURS: dict[Condition, str] = {
    "waiting": IDLE,
    "alive": OK,
    "stopped": OPERATOR,  # the operator's own choice: blue, never the fault red
    "faulted": BAD,
    "stale": WARN,
    "lost": BAD,
}

_KINDS = {
    "BusCommunicationError": "bus lost",
    "ErrorBudgetExceeded": "bus errors over budget",
    "PortNotFoundError": "serial port missing",
    "PortBusyError": "serial port busy",
    "PortPermissionError": "serial port not accessible",
    "PortError": "serial port",
    "MotorStatusError": "motor refused",
    "MotorMismatchError": "motors do not match the config",
}
_CLASS_PREFIX = re.compile(r"^\s*([A-Z]\w*(?:Error|Exceeded|Exception)):\s*")
_TEMP_ROOTS = sorted({"/tmp", "/var/tmp", "/dev/shm", "/var/folders", tempfile.gettempdir().rstrip("/")}, key=len)
_PATH = re.compile(
    r"/dev/pts/\d+|(?:" + "|".join(re.escape(r) for r in reversed(_TEMP_ROOTS)) + r")(?:/[^\s'\"`,;()\[\]<>]*)?"
)
_SENTENCE_END = re.compile(r"(?<=[^.\s])\.\s+(?=[A-Z(`])")
_TERSE = (("There is no status packet!", "no status packet"), ("attempt(s)", "attempts"))
"""The SDK's wordings shortened for the one-line summary (the details keep them)."""
STOP_HOLD_REASON = "stop button"
"""The hold reason of an agent obeying STOP (agents/agent.py)."""


def condition(*, has_state: bool, token_alive: bool, age_s: float | None, fault: str, stopped: bool) -> Condition:
    """An arm's condition.

    - ``waiting``: no state from it yet.
    - ``lost``: its states stopped coming and its liveliness token is gone (the process ended).
    - ``stale``: its token is there but its states stopped coming (a stalled or starved process).
    - ``faulted``: it publishes fresh states with a latched fault. An agent that lost its bus
      withdraws its token but keeps publishing: that arm is faulted, not lost.
    - ``stopped``: STOP is in force (the operator's state, not a fault).
    - ``alive``: running.
    """
    if not has_state:
        return "waiting"
    if age_s is None or age_s > STALE_S:
        return "stale" if token_alive else "lost"
    if fault:
        return "faulted"
    return "stopped" if stopped else "alive"


def scrub_paths(text: str) -> str:
    """``text`` with temporary paths (``/tmp/...``, ``/dev/pts/N``, the temp dir) replaced by words.

    A real port such as ``/dev/ttyUSB0`` or ``/dev/serial/by-id/...`` is kept: it names the
    adapter to check. A sentence's full stop after a path stays.
    """

    def word(m: re.Match) -> str:
        path = m.group(0)
        tail = len(path) - len(path.rstrip(".:"))
        core, end = path[: len(path) - tail], path[len(path) - tail :]
        is_pty = core.startswith("/dev/pts/") or core.endswith(".pty") or "pty" in core.rsplit("/", 1)[-1]
        return ("the pty" if is_pty else "a temporary path") + end

    return _PATH.sub(word, text)


def _cut(text: str, max_chars: int) -> str:
    text = " ".join(text.split())
    return text if len(text) <= max_chars else text[: max_chars - 1].rstrip() + "…"


def split_fault(fault: str) -> tuple[str, str, bool]:
    """(kind, first sentence, whether the bus answers again) of an agent's fault text."""
    text = fault.strip()
    answers_again = RECOVER_SUFFIX in text
    text = text.replace(RECOVER_SUFFIX, "").strip()
    kind = ""
    m = _CLASS_PREFIX.match(text)
    if m:
        kind = _KINDS.get(m.group(1), m.group(1))
        text = text[m.end() :]
    elif text.startswith("internal error:"):
        kind, text = "internal error", text[len("internal error:") :].strip()
    first = _SENTENCE_END.split(text, maxsplit=1)[0].strip().rstrip(".")
    return kind, first, answers_again


def summary(fault: str, max_chars: int = SUMMARY_MAX_CHARS) -> str:
    """One line about a fault: its kind and first sentence, no temporary path, at most ``max_chars``."""
    kind, first, answers_again = split_fault(fault)
    text = scrub_paths(first)
    for long, short in _TERSE:
        text = text.replace(long, short)
    if kind:
        text = f"{kind}: {text}" if text else kind
    line = _cut(text, max_chars)
    return line + (" · the bus answers again: press Recover" if answers_again else "")


_BUS_KINDS = frozenset(_KINDS.values())


def hint(fault: str, *, emulated: bool, port: str) -> str:
    """What to do about a fault, for the bus it happened on (emulated on a pty, or real)."""
    kind, _first, answers_again = split_fault(fault)
    if answers_again:
        return "The bus answers again: press Recover faulted arms to re-arm it (Goal = Present before torque on)."
    if kind == "internal error":
        return "An internal error of the agent: its log has the traceback; press Recover faulted arms to re-arm."
    if kind not in _BUS_KINDS:
        return "Press Recover faulted arms once the cause is fixed (the details say what each joint needs)."
    if emulated:
        return (
            "This is an emulated bus: look at the output of its `igbt emulate` (did it exit, or starve "
            "for CPU on a loaded machine?). Restart it, then press Recover faulted arms."
        )
    return (
        "Check the motors' power and the daisy-chain cable, then press Recover faulted arms. "
        f"`igbt scan --port {port}` lists what answers on the bus."
    )


def is_hardware_text(fault: str) -> bool:
    """Whether ``fault`` is only the agent's description of Hardware Error Status bits."""
    lines = [ln for ln in fault.replace("; joint '", "\njoint '").splitlines() if ln.strip()]
    return bool(lines) and all(ln.startswith("joint '") for ln in lines)


@dataclass(frozen=True)
class ArmFacts:
    """What the panel knows about one arm, as plain values."""

    name: str
    condition: Condition
    tick_rate_hz: float = 0.0
    latency_ms: float | None = None
    bus_errors: int = 0
    fault: str = ""
    holding: bool = False
    hold_reason: str = ""
    age_s: float | None = None
    emulated: bool = False
    port: str = ""
    hardware: list[tuple[str, str]] = field(default_factory=list)
    """Decoded Hardware Error Status: (``joint1 (ID 1): overload``, what to do) per set bit."""


def _badge(text: str, colour: str) -> str:
    return (
        f'<span style="background:{colour};color:white;border-radius:4px;padding:0 6px;'
        f'font-size:0.85em;white-space:nowrap">{html.escape(text)}</span>'
    )


def condition_badge(name: str, cond: Condition) -> str:
    """``leader faulted`` and the like, coloured by condition (used in the process row too)."""
    return _badge(f"{name} {cond}", COLOURS[cond])


def _shows_hold(facts: ArmFacts) -> bool:
    """A hold worth its own badge: not the fault again, not STOP (the condition says those)."""
    r = facts.hold_reason.strip()
    if not facts.holding or facts.condition in ("stale", "lost", "waiting"):
        return False
    if facts.condition == "stopped" and r == STOP_HOLD_REASON:
        return False
    return not (facts.fault and (r in ("fault", "") or r in facts.fault or facts.fault in r))


def arm_html(facts: ArmFacts) -> str:
    """One arm in one line; with a fault, the line is the summary of a folded ``<details>``."""
    name = html.escape(facts.name)
    cond = facts.condition
    parts = [f"<b>{name}</b> " + _badge(cond, COLOURS[cond])]
    if cond == "waiting":
        parts.append("no state yet")
    elif cond in ("alive", "stopped"):  # figures of a faulted, stale or lost arm are from before: blanked
        parts.append(f"{facts.tick_rate_hz:.0f} Hz")
        if facts.latency_ms is not None:
            parts.append(f"latency {facts.latency_ms:.2f} ms")
    else:
        parts.append("rate &ndash;")
    if cond in ("stale", "lost"):
        parts.append(f"no state for {STALE_S:g} s")  # no counting age: the line stays still
    if cond != "waiting":
        parts.append(f"bus errors {facts.bus_errors}")
    if cond == "stopped":
        parts.append("held by STOP")
    if _shows_hold(facts):
        parts.append(_badge("hold: " + _cut(scrub_paths(facts.hold_reason), 60), WARN))
    folded = bool(facts.fault or facts.hardware)
    hardware_only = bool(facts.hardware) and (not facts.fault or is_hardware_text(facts.fault))
    if hardware_only:
        labels = ", ".join(lbl for lbl, _ in facts.hardware)
        parts.append(html.escape(_cut("hardware error: " + labels, SUMMARY_MAX_CHARS)))
    elif facts.fault:
        parts.append(html.escape(summary(facts.fault)))
    line = " · ".join(parts)
    if not folded:
        return f'<div class="igbt-arm" style="white-space:nowrap;overflow:hidden;text-overflow:ellipsis">{line}</div>'
    rows = []
    if facts.fault and not hardware_only:
        rows.append(f'<div style="white-space:pre-wrap;overflow-wrap:anywhere">{html.escape(facts.fault)}</div>')
    rows += [f"<div>{html.escape(lbl)}: {html.escape(fix)}</div>" for lbl, fix in facts.hardware]
    if _shows_hold(facts) and _cut(scrub_paths(facts.hold_reason), 60) != facts.hold_reason:  # cut on the line
        rows.append(f"<div>hold: {html.escape(facts.hold_reason)}</div>")
    rows.append(f"<div><i>{html.escape(hint(facts.fault, emulated=facts.emulated, port=facts.port))}</i></div>")
    return (
        '<details class="igbt-arm"><summary style="cursor:pointer">'
        + line
        + '</summary><div style="margin-left:1em;font-size:0.95em">'
        + "".join(rows)
        + "</div></details>"
    )


def pair_line_text(pair: str, reason: str, faulted_arms: set[str]) -> tuple[str, str]:
    """(text, colour) of a gated-off pair: STOP as the operator's state; an arm's fault named, not
    repeated (the arm's line has it)."""
    if reason == "stopped":
        return f"{pair}: stopped by the operator (Release to resume)", OPERATOR
    arm = reason.split(" ", 1)[0].removesuffix(":")  # "leader: <fault>", "leader lost (liveliness)"
    if arm in faulted_arms:  # a faulted agent withdraws its token: the coordinator says "lost"
        return f"{pair} gated off: {arm} faulted (see its line)", BAD
    return f"{pair} gated off: {_cut(scrub_paths(reason), SUMMARY_MAX_CHARS)}", WARN


def mentions_pty(text: str) -> bool:
    """Whether ``text`` names a pseudo-terminal (the emulator's bus) or a temporary path."""
    return any(
        m.group(0).startswith("/dev/pts/") or "pty" in m.group(0).rsplit("/", 1)[-1] for m in _PATH.finditer(text)
    )
