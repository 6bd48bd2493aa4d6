"""The UI's stop signals end it even when a native call holds the GIL past the grace period."""

from __future__ import annotations

import signal
import subprocess
import sys

# A process that takes SIGTERM the way `igbt ui` does while serving, then holds the GIL in one
# long native call (a regular expression that backtracks for minutes), so the grace timer's
# thread never runs: only the kernel's SIGALRM can end it.
STUCK = """
import os, re, signal, threading
from server.ui import ui_cli
ui_cli.STOP_GRACE_S, ui_cli.ALARM_EXTRA_S = 0.5, 0.5
handler = ui_cli._StopSignals(threading.Event())
handler.serving = True
signal.signal(signal.SIGTERM, handler)
os.kill(os.getpid(), signal.SIGTERM)
print("stuck", flush=True)
re.match(r"(a+)+$", "a" * 64 + "b")
print("unreachable", flush=True)
"""


def test_a_ui_stuck_in_a_native_call_is_ended_by_the_kernel_after_its_grace() -> None:
    # Without the alarm the regular expression runs for minutes and the run times out.
    r = subprocess.run([sys.executable, "-c", STUCK], capture_output=True, text=True, timeout=120)
    assert "stuck" in r.stdout and "unreachable" not in r.stdout, r.stdout + r.stderr
    assert r.returncode == -signal.SIGALRM, (r.returncode, r.stderr)
