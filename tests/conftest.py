"""Shared fixtures (a fresh loopback endpoint for Zenoh) and the rerun policy.

Whole-system tests (real router, coordinator and agent processes, emulated buses,
a browser, network namespaces) depend on the scheduler of a 2-core machine: when
other work loads it heavily, an agent can miss its deadman and a pair gates off,
which is the safe and intended behaviour but fails a test that expects teleop.
Those modules get one rerun on failure; a second failure fails the suite. The
reruns are reported in pytest's summary ("R"), and the end of the run prints why each
test was rerun (the first failure's traceback, which the rerun plugin does not show).
"""

from __future__ import annotations

import pytest
from rig_runner import free_tcp_port


@pytest.fixture
def endpoint() -> str:
    """A fresh Zenoh TCP endpoint on loopback."""
    return f"tcp/127.0.0.1:{free_tcp_port()}"


#: Test modules that run the whole system in real processes (see the module docstring).
WHOLE_SYSTEM_MODULES = ("test_runtime_pair", "test_rigs_end_to_end", "test_ui_browser", "test_ui_operator",
                        "test_netns_teleop", "test_experiment_pair", "test_faults_bus", "test_faults_process",
                        "test_faults_wire", "test_faults_local", "test_recording_record",
                        "test_recording_replay", "test_recording_replay_drive", "test_recording_replay_e2e",
                        "test_demo", "test_faults_hostile", "test_launcher_hardening", "test_packaging")


def pytest_collection_modifyitems(config, items):
    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if item.module.__name__.rsplit(".", 1)[-1] in WHOLE_SYSTEM_MODULES:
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
        for line in lines[-40:]:   # the end of the traceback: the assertion and its message
            terminalreporter.write_line("    " + line)
