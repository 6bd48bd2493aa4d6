"""`igbt bench --flamegraphs`: py-spy records a real process and writes its flame graph."""

from __future__ import annotations

import subprocess
import sys
import time

from server.flamegraphs import FlameGraphs

BUSY = "import time\ndef spin_here():\n    while True:\n        sum(range(1000))\nspin_here()\n"


def test_a_running_process_gets_an_svg_naming_its_hot_function(tmp_path) -> None:
    target = subprocess.Popen([sys.executable, "-c", BUSY])
    try:
        time.sleep(0.3)  # the interpreter is up
        svgs = FlameGraphs(tmp_path, "case", {"spinner": target.pid, "gone": 2**22 + 7}, 1.0).wait()
    finally:
        target.kill()
        target.wait()
    assert svgs == [tmp_path / "case-spinner.svg"], "one SVG for the live process, none for the missing one"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["case-spinner.svg"], "no empty graph left behind"
    text = svgs[0].read_text()
    assert text.startswith("<?xml") and "spin_here" in text
