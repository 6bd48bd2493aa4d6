"""Results of the fault-injection suite: each scenario test records what it saw; the report in
docs/reliability.md is generated from these records (server/tools/reliability_report.py).

Records are JSON lines in test-artifacts/reliability.jsonl, one per scenario run (a test that
fails before recording leaves none, and the report marks the scenario as not run).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"
RESULTS = ARTIFACTS / "reliability.jsonl"


def record(scenario: int, name: str, expected: str, measured: str, passed: bool, **figures: float) -> None:
    """Append one scenario's outcome (``measured``: what the time to the safe state was, in words)."""
    ARTIFACTS.mkdir(exist_ok=True)
    row = {
        "scenario": scenario,
        "name": name,
        "expected": expected,
        "measured": measured,
        "passed": bool(passed),
        "figures": {k: round(float(v), 4) for k, v in figures.items()},
        "at": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    with RESULTS.open("a") as f:
        f.write(json.dumps(row) + "\n")


class Stopwatch:
    """Time from :meth:`start` until a condition first holds (polled), in milliseconds."""

    def __init__(self) -> None:
        self.t0 = time.monotonic()

    def start(self) -> Stopwatch:
        self.t0 = time.monotonic()
        return self

    def first(self, predicates: dict, timeout_s: float, poll_s: float = 0.002) -> dict[str, float | None]:
        """For each named condition, the time it first held (None: not within ``timeout_s``)."""
        out: dict[str, float | None] = dict.fromkeys(predicates)
        deadline = self.t0 + timeout_s
        while time.monotonic() < deadline and any(v is None for v in out.values()):
            now = (time.monotonic() - self.t0) * 1e3
            for k, pred in predicates.items():
                if out[k] is None and pred():
                    out[k] = now
            time.sleep(poll_s)
        return out

    def until(self, predicate, timeout_s: float, poll_s: float = 0.002) -> float | None:
        deadline = self.t0 + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return (time.monotonic() - self.t0) * 1e3
            time.sleep(poll_s)
        return (time.monotonic() - self.t0) * 1e3 if predicate() else None
