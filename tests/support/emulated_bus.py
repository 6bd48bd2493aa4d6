"""Start `igbt emulate` as a real process for a test and stop it again (SIGTERM, clean exit).

Used by the outside-client tests (tests/test_lerobot_driver.py, tests/test_easy_sdk.py): the
clients open the pty the command links, exactly as they would open /dev/ttyUSB0. Their
dynamixel-sdk PortHandler is swapped for ``PatientPort``, which only waits longer for answers.
"""

from __future__ import annotations

import os
import selectors
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import tomllib
from dynamixel_sdk import PortHandler

ROOT = Path(__file__).resolve().parents[2]
KOCH = ROOT / "configs" / "koch.toml"
XM430 = ROOT / "configs" / "xm430_pair.toml"


#: Added to dynamixel-sdk's per-answer timeout (about 35 ms). The emulators run beside other test
#: suites on 2 cores, where a starved emulator has answered more than tests/support/sim_port.py's 150 ms
#: late; these tests check what the clients see, not when (answer timing is benchmarks/' job).
ANSWER_MARGIN_MS = 1000.0


class PatientPort(PortHandler):
    """dynamixel-sdk's PortHandler whose per-answer timeout has ``ANSWER_MARGIN_MS`` more."""

    def setPacketTimeout(self, packet_length):
        super().setPacketTimeout(packet_length)
        self.packet_timeout += ANSWER_MARGIN_MS


def rig_config(path: Path) -> dict:
    with path.open("rb") as f:
        return tomllib.load(f)


@contextmanager
def emulated_bus(config: Path, arm: str, link: Path, startup_s: float = 60.0) -> Iterator[str]:
    """Runs ``igbt emulate --config CONFIG --arm ARM --link LINK``; yields the link once the
    command printed it (its one stdout line). On exit: SIGTERM, and the command must exit 0."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "emulate", "--config", str(config), "--arm", arm, "--link", str(link)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stderr is not None
    try:
        sel = selectors.DefaultSelector()
        sel.register(proc.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + startup_s
        line = ""
        while not line and time.monotonic() < deadline and proc.poll() is None:
            if sel.select(timeout=0.2):
                line = proc.stdout.readline().strip()
        sel.close()
        if line != str(link) or not os.path.islink(line):
            proc.kill()
            raise AssertionError(
                f"igbt emulate {config.name} {arm} did not come up (stdout {line!r}):\n{proc.stderr.read()[-3000:]}"
            )
        yield line
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    assert proc.returncode == 0, (
        f"igbt emulate {config.name} {arm} exited {proc.returncode}:\n{proc.stderr.read()[-3000:]}"
    )
