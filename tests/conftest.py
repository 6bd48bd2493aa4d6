"""Shared fixtures (a fresh loopback endpoint for Zenoh), the test helpers' folder and the
rerun policy.

The helpers the tests share (rig runners, emulated buses, network namespaces, the browser,
synthetic datasets) live in tests/support/, which this file puts on ``sys.path``: a test
imports them by module name (``from rig_runner import RigRun``), and so do the scripts in
there that run in other interpreters (LeRobot's venv, a network namespace).

Whole-system tests (real router, coordinator and agent processes, emulated buses,
a browser, network namespaces) carry the ``system`` marker (``pytestmark``). They depend
on the scheduler of a 2-core machine: when other work loads it heavily, an agent can miss
its deadman and a pair gates off, which is the safe and intended behaviour but fails a test
that expects teleop. Those tests get one rerun on failure; a second failure fails the suite.
The reruns are reported in pytest's summary ("R"), and the end of the run prints why each
test was rerun (the first failure's traceback, which the rerun plugin does not show).
``make test-fast`` runs what is neither ``system`` nor ``slow``: the unit tests.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent / "support"))

from rig_runner import free_tcp_port


@pytest.fixture
def endpoint() -> str:
    """A fresh Zenoh TCP endpoint on loopback."""
    return f"tcp/127.0.0.1:{free_tcp_port()}"


def pytest_collection_modifyitems(config, items):
    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if item.get_closest_marker("system") is not None:
            item.add_marker(pytest.mark.flaky(reruns=1, reruns_delay=2))


_RERUN_REASONS: list[tuple[str, str]] = []


def pytest_runtest_logreport(report):
    if report.outcome == "rerun":
        _RERUN_REASONS.append((report.nodeid, report.longreprtext))


def pytest_terminal_summary(terminalreporter):
    if not _RERUN_REASONS:
        return
    terminalreporter.section("why tests were rerun (first failure of each)")
    for nodeid, text in _RERUN_REASONS:
        lines = text.splitlines()
        terminalreporter.write_line(f"{nodeid}:")
        for line in lines[-40:]:  # the end of the traceback: the assertion and its message
            terminalreporter.write_line("    " + line)
