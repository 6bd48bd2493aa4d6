"""`igbt demo` as a subprocess for the UI's browser tests, benchmark and screenshot.

The demo runs every process of the rig on this machine (router, coordinator, emulated
buses, agents and, unless ``--no-ui``, `igbt ui`). On a small shared machine two things
keep it up while a headless browser renders beside it:

- :func:`priority_argv`: as root, the rig runs at nice -10 (as server/experiments'
  harness does); the UI lowers itself by 10 again and chromium runs at +10
  (tests/support/chromium.py).
- :func:`lenient_config`: a copy of a rig config with a larger bus error budget per
  tick, so that one late reply of an emulated bus does not end the demo (an agent
  exits on a bus fault). The rig is otherwise the same.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

from agents.config import load_rig
from server.launcher import Child, igbt_argv

READY = "Ctrl+C stops everything"


def priority_argv(argv: list[str]) -> list[str]:
    return ["nice", "-n", "-10", *argv] if os.geteuid() == 0 else argv


def lenient_config(config: Path, folder: Path, retries_per_tick: int = 6, rate_hz: float | None = None) -> Path:
    """``config`` copied into ``folder`` with relative URDF paths made absolute and a larger error budget;
    ``rate_hz`` (optional) replaces every agent's loop rate (functional tests need no 500 Hz)."""
    text = config.read_text()
    if rate_hz is not None:
        text = re.sub(r"^(\s*rate_hz\s*=\s*)[0-9.eE+-]+", lambda m: f"{m.group(1)}{rate_hz}", text, flags=re.M)
    text = re.sub(
        r'^(\s*urdf\s*=\s*")([^"/][^"]*)"',
        lambda m: f'{m.group(1)}{(config.parent / m.group(2)).resolve()}"',
        text,
        flags=re.M,
    )
    rig = load_rig(config)
    text = re.sub(r"^error_budget\s*=.*$\n?", "", text, flags=re.M)  # replaced by the tables below
    for arm in rig.arms:
        if "error_budget" not in text or f"[arms.{arm}.bus.error_budget]" not in text:
            text += (
                f"\n[arms.{arm}.bus.error_budget]\nretries_per_tick = {retries_per_tick}\nmax_errors_in_window = 200\n"
            )
    path = folder / config.name
    path.write_text(text)
    load_rig(path)  # still a valid rig
    return path


def start_demo(config: Path, endpoint: str, *extra: str, attempts: int = 2, timeout_s: float = 90.0) -> Child:
    """`igbt demo --config CONFIG --listen ENDPOINT EXTRA...` up to its ready line, retried if it dies early."""
    child = None
    for attempt in range(1, attempts + 1):
        child = Child(
            "demo",
            priority_argv(igbt_argv("demo", "--config", str(config), "--listen", endpoint, *extra)),
            lambda line: READY in line,
            echo=False,
        )
        try:
            child.wait_ready(timeout_s)
            time.sleep(1.0)
            if child.proc.poll() is None:
                return child
        except Exception:
            if attempt == attempts:
                raise
        child.stop()
        print(f"igbt demo died while starting (attempt {attempt}):\n" + "\n".join(child.lines[-10:]))
    assert child is not None, "attempts must be at least 1"
    raise AssertionError("igbt demo did not stay up:\n" + "\n".join(child.lines[-20:]))


def tail(child: Child, n: int = 20) -> str:
    return "\n".join(child.lines[-n:])
