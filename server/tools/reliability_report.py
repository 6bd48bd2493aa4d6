"""Write the fault-suite table of docs/reliability.md from the suite's own records.

The scenario tests (tests/test_faults_*.py, tests/test_netns_teleop.py, ...) append one JSON line
per run to test-artifacts/reliability.jsonl (tests/support/reliability.py). This tool keeps the newest
record of each (scenario, name), lists the issue's 14 scenarios in order, marks those with no
record as "not run", and replaces the text between the table markers in docs/reliability.md.

Example:  python -m server.tools.reliability_report [--results test-artifacts/reliability.jsonl]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent
RESULTS = ROOT / "test-artifacts" / "reliability.jsonl"
DOC = ROOT / "docs" / "reliability.md"
START, END = "<!-- fault-table:start -->", "<!-- fault-table:end -->"

SCENARIOS = {
    1: "sporadic no-status / CRC errors; past the error budget",
    2: "follower bus unplugged, then replugged",
    3: "an agent SIGKILLed, then restarted",
    4: "coordinator killed; network partition",
    5: "late, duplicated, reordered samples",
    6: "overload / overheating / electrical shock on a joint",
    7: "leader and follower far apart at start or reconnect",
    8: "commands that jump or leave the joint limits",
    9: "malformed, truncated, NaN/Inf, wrong-length, unknown-field messages",
    10: "busy port, missing device, wrong IDs or models, wrong baud rate",
    11: "Ctrl+C, SIGTERM, an exception after arming, a second Ctrl+C",
    12: "loop overruns under CPU load",
    13: "gravity model raising or returning absurd values",
    14: "recording during faults",
}


def load(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except ValueError:
            continue
    newest: dict[tuple, dict] = {}
    for r in rows:
        newest[(r["scenario"], r["name"])] = r
    return sorted(newest.values(), key=lambda r: (r["scenario"], r["name"]))


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def table(rows: list[dict]) -> str:
    lines = ["| # | scenario | expected | measured | pass |", "|---|---|---|---|---|"]
    by_scenario: dict[int, list[dict]] = {}
    for r in rows:
        by_scenario.setdefault(r["scenario"], []).append(r)
    for n, title in SCENARIOS.items():
        runs = by_scenario.get(n)
        if not runs:
            lines.append(f"| {n} | {_cell(title)} | | not run in the recorded suite | - |")
            continue
        for r in runs:
            lines.append(
                f"| {n} | {_cell(r['name'])} | {_cell(r['expected'])} | {_cell(r['measured'])} | "
                f"{'yes' if r['passed'] else '**no**'} |"
            )
    stamps = sorted(r["at"] for r in rows)
    when = f"Recorded {stamps[0]} to {stamps[-1]}." if stamps else "No records yet."
    return f"{when}\n\n" + "\n".join(lines)


def write(doc: Path, rows: list[dict]) -> None:
    text = doc.read_text() if doc.is_file() else "# Reliability\n"
    block = f"{START}\n{table(rows)}\n{END}"
    if START in text and END in text:
        head, rest = text.split(START, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip() + "\n\n## Fault suite\n\n" + block + "\n"
    doc.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m server.tools.reliability_report",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--doc", type=Path, default=DOC)
    args = ap.parse_args(argv)
    rows = load(args.results)
    write(args.doc, rows)
    print(f"{args.doc}: {len(rows)} records, scenarios {sorted({r['scenario'] for r in rows})}")
    return 0


if __name__ == "__main__":
    from server.cli import run_tool

    sys.exit(run_tool("python -m server.tools.reliability_report", main))
