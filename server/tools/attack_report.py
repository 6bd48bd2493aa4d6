"""Write the attack-battery table of docs/reliability.md from a run of ``igbt attack --json``.

``igbt attack --write-doc`` does the same at the end of its run. The text between the markers
``<!-- attack:begin -->`` and ``<!-- attack:end -->`` is replaced (the section "Attack battery
(issue 13)" is added at the end of the document when it has no markers yet): the command, when
and where it ran (load average), the verdict table, and the forged authorised stream's largest
speed and step against the follower's configured limit (issue 13, deliverable 4).

Example:  python -m server.tools.attack_report --json attack.json [--doc docs/reliability.md]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent
DOC = ROOT / "docs" / "reliability.md"
START, END = "<!-- attack:begin -->", "<!-- attack:end -->"
SECTION = "## Attack battery (issue 13)"


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _f(v, fmt: str = ".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)


def _pct(v) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.0f} %"


def _rejected(r: dict) -> str:
    items = sorted(r["rejected"].items(), key=lambda kv: -kv[1])
    name = lambda k: k if "." in k else f"{k} agent"  # noqa: E731 - an agent's total is keyed by its arm
    return ", ".join(f"{name(k)} {v}" for k, v in items[:4]) + (" ..." if len(items) > 4 else "") if items else "none"


def table(result: dict) -> str:
    leader, follower = result["leader"], result["follower"]
    lines = [
        "| trial | sent | follower / leader displacement (rad) | follower max speed (rad/s) | "
        "tick rate min leader / follower (Hz) | ticks held leader / follower | alive | engaged again | "
        "latched faults | rejections counted | "
        "verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in result["trials"]:
        rate = " / ".join(_f(r["rate_min_hz"].get(a), ".0f") for a in (leader, follower))
        held = " / ".join(_pct(r.get("held", {}).get(a)) for a in (leader, follower))
        again = f"yes, {_f(r['reengage_s'], '.1f')} s" if r["reengaged"] else "**no**"
        faults = "; ".join(r["faults"])[:160] or "none"
        if r["recovered"] is not None:
            faults += " (recovered)" if r["recovered"] else " (recover failed)"
        verdict = "pass" if r["passed"] else "**FAIL**: " + "; ".join(r["reasons"])
        lines.append(
            f"| {_cell(r['name'])} | {_cell(r['sent'])} | {_f(r['follower_displacement_rad'])} / "
            f"{_f(r['leader_displacement_rad'])} | {_f(r['follower_max_speed_rad_s'], '.2f')} | {rate} | {held} | "
            f"{'yes' if r['alive'] else '**no**: ' + ', '.join(r['dead'])} | {again} | {_cell(faults)} | "
            f"{_cell(_rejected(r))} | {_cell(verdict)} |"
        )
    return "\n".join(lines)


def deliverable4_text(result: dict) -> str:
    d = result.get("deliverable4")
    if not d:
        return "The forged authorised stream was not part of this run."
    return (
        f"**Forged authorised stream (deliverable 4).** Largest follower speed {d['max_speed_rad_s']:.2f} rad/s "
        f"(true joint speed; {d['max_speed_fd_rad_s']:.2f} rad/s from successive ground-truth positions) "
        f"against the configured `max_speed_rad_s` = {d['speed_limit_rad_s']:g} (pass bound "
        f"{d['speed_bound_rad_s']:.2f}); largest step between two ground-truth samples {d['max_step_rad']:.3f} rad "
        f"in {d['step_dt_ms']:.0f} ms of emulator time (allowed at the bound: {d['step_allowed_rad']:.3f} rad); "
        f"largest change of the goal the follower agent wrote, tick to tick while following, "
        f"{d['max_goal_step_rad']:.4f} rad "
        f"(its per-tick limit {d['goal_step_limit_rad']:.4f} rad). The follower went "
        f"{d['follower_displacement_rad']:.2f} rad towards the forged goal (the leader moved "
        f"{d['leader_displacement_rad']:.2f} rad meanwhile). "
        f"{'Within the limit.' if d['passed'] else '**Not within the limit.**'}"
    )


def markdown(result: dict) -> str:
    lb, la = result["load_before"], result["load_after"]
    fails = result["failed"]
    summary = (
        f"{len(result['trials'])} trials, all pass."
        if result["passed"]
        else f"{len(result['trials'])} trials, {len(fails)} fail: {', '.join(fails)}."
    )
    crit = result["criteria"]
    head = (
        f"Run of {result['started']} to {result['finished']}: `{result['command']}` on "
        f"{'an attached' if result['attached'] else 'its own'} emulated rig `{result['rig']}` "
        f"({result['machine']['cpus']} CPUs; load average (1/5/15 min) before "
        f"{lb[0]:.2f} {lb[1]:.2f} {lb[2]:.2f}, after {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}). "
        f"Scripted operator: a hand holding the leader ({crit.get('hand_stiffness_n_m_per_rad', 0):g} N·m/rad, "
        f"at most {crit.get('hand_max_torque_n_m', 0):g} N·m) and moving its first joint "
        f"±{crit.get('push_rad', 0):g} rad in {crit['push_period_s']:g} s. {summary}"
        + (
            f" The rig was brought up again {result['restarts']} time(s) after a process died."
            if result["restarts"]
            else ""
        )
        + (
            f" Start-up failed {len(result.get('start_failures', []))} time(s) before the rig came up "
            f"(first: {_cell(result['start_failures'][0][:200])})."
            if result.get("start_failures")
            else ""
        )
    )
    return f"{head}\n\n{table(result)}\n\n{deliverable4_text(result)}"


INTRO = """`igbt attack` (server/attack.py, the trials in server/attack_trials.py) brings up the emulated
rig (router, coordinator, one `igbt emulate` and one `igbt agent` per arm, real processes over
loopback Zenoh) or attaches to a running one on loopback (`--connect`), has a virtual hand move the
leader slowly through `sim/operator` so the pair teleoperates, and sends each hostile input of
issue 13 in turn. The pass criteria are constants at the top of server/attack.py: for a rejected
attack, neither arm moves 0.2 rad or more from its pose before the trial (the emulators' ground
truth, `sim/world`), settings stay as they were, and the receivers count the rejection; for every
trial, the follower never runs faster than 1.1 x its `max_speed_rad_s` nor steps between two
ground-truth samples more than that speed allows, each agent keeps at least half its configured
tick rate and its loop never stalls 0.5 s (from its own stamps), no process dies, no fault latches
(a latched fault is recovered and fails the trial) and the pair engages again within 5 s.
`python -m server.tools.attack_report --json attack.json` (or `igbt attack --write-doc`) writes the
block below, one table per rig (a run replaces its rig's table)."""


def _rig_block(result: dict) -> str:
    name = result["rig"]
    return f"<!-- attack-rig:{name} -->\n### `{name}`\n\n{markdown(result)}\n<!-- attack-rig-end:{name} -->"


def _rig_blocks(block: str) -> dict[str, str]:
    """The per-rig blocks inside the attack block, by rig name, in their order."""
    out: dict[str, str] = {}
    rest = block
    while "<!-- attack-rig:" in rest:
        start = rest.index("<!-- attack-rig:")
        name = rest[start + len("<!-- attack-rig:") : rest.index(" -->", start)]
        end_marker = f"<!-- attack-rig-end:{name} -->"
        if end_marker not in rest[start:]:
            break
        end = rest.index(end_marker, start) + len(end_marker)
        out[name] = rest[start:end]
        rest = rest[end:]
    return out


def write(doc: Path, result: dict) -> None:
    """Put ``result``'s table into ``doc``: its rig's block is replaced, other rigs' blocks are kept."""
    text = doc.read_text() if doc.is_file() else "# Reliability\n"
    blocks: dict[str, str] = {}
    if START in text and END in text:
        blocks = _rig_blocks(text.split(START, 1)[1].split(END, 1)[0])
    blocks[result["rig"]] = _rig_block(result)
    block = f"{START}\n" + "\n\n".join(blocks.values()) + f"\n{END}"
    if START in text and END in text:
        head, rest = text.split(START, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip() + f"\n\n{SECTION}\n\n{INTRO}\n\n{block}\n"
    doc.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m server.tools.attack_report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--json",
        dest="json_paths",
        type=Path,
        action="append",
        required=True,
        help="the output of igbt attack --json (repeatable: one per rig)",
    )
    ap.add_argument("--doc", type=Path, default=DOC)
    ap.add_argument("--markdown", type=Path, help="also write the block to this file")
    args = ap.parse_args(argv)
    results = []
    for path in args.json_paths:
        try:
            results.append(json.loads(path.read_text()))
        except (OSError, ValueError) as exc:
            print(
                f"attack_report: error: cannot read {path}: {exc}; give the file igbt attack --json wrote",
                file=sys.stderr,
            )
            return 1
    for result in results:
        write(args.doc, result)
        print(f"{args.doc}: attack table of {result['rig']}, {len(result['trials'])} trials")
    if args.markdown:
        args.markdown.write_text("\n\n".join(markdown(r) for r in results) + "\n")
    return 0


if __name__ == "__main__":
    from server.cli import run_tool

    sys.exit(run_tool("python -m server.tools.attack_report", main))
