"""Flame graphs of a running rig's processes, recorded by py-spy while a benchmark measures.

``igbt bench --flamegraphs DIR`` starts one ``py-spy record`` per process (each agent, the
coordinator, each emulated bus, the router) for the measurement window and writes
``DIR/<rig>-<rate>Hz-<process>.svg``. py-spy samples from outside the process (``--nonblocking``:
it never stops the target), but its own sampling takes CPU on a small machine, so the rates and the
CPU budget of a run with flame graphs are not the figures to publish: run without them for those.
"""

from __future__ import annotations

import logging
import shutil
import subprocess
import sys
from pathlib import Path

log = logging.getLogger(__name__)
SAMPLE_RATE_HZ = 250
"""py-spy's samples per second per process: enough for a profile of a few seconds, light on the CPU."""


def py_spy() -> str:
    """The py-spy executable (beside this Python, else on PATH), or an error that says how to get it."""
    here = Path(sys.executable).with_name("py-spy")
    found = str(here) if here.exists() else shutil.which("py-spy")
    if found is None:
        raise RuntimeError("--flamegraphs needs py-spy: pip install py-spy (it is in the [test] extra)")
    return found


class FlameGraphs:
    """One ``py-spy record`` per process for ``seconds``; :meth:`wait` returns the SVGs written."""

    def __init__(self, out_dir: Path, prefix: str, pids: dict[str, int], seconds: float) -> None:
        out_dir.mkdir(parents=True, exist_ok=True)
        exe = py_spy()
        self.procs: dict[Path, subprocess.Popen] = {}
        for name, pid in sorted(pids.items()):
            svg = out_dir / f"{prefix}-{name}.svg"
            cmd = [exe, "record", "--pid", str(pid), "--duration", str(max(1, round(seconds)))]
            cmd += ["--rate", str(SAMPLE_RATE_HZ), "--nonblocking", "--format", "flamegraph", "--output", str(svg)]
            self.procs[svg] = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    def wait(self, timeout_s: float = 60.0) -> list[Path]:
        written = []
        for svg, proc in self.procs.items():
            try:
                _, err = proc.communicate(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                err = "py-spy did not finish"
            if proc.returncode == 0 and svg.exists():
                written.append(svg)
            else:
                svg.unlink(missing_ok=True)  # py-spy may leave an empty graph behind
                last = (err or "").strip().splitlines()[-1:] or ["no output"]
                log.warning("no flame graph %s: py-spy said %s", svg.name, last[0].strip())
        return written
