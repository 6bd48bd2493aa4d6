"""Shared pieces of the fault suite (tests/test_faults_*.py): the emulated XM430 pair as a
module fixture, fault injection through the emulators' side channel, and the predicates the
scenarios wait on."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from rig_runner import RigRun, free_tcp_port

from agents import messages as wire
from server.launcher import Child

CONFIG = Path(__file__).resolve().parents[2] / "configs" / "xm430_pair.toml"


@pytest.fixture(scope="module")
def run():
    """The xm430_pair rig: router, coordinator and agents as processes, `igbt emulate` buses."""
    with RigRun(CONFIG, f"tcp/127.0.0.1:{free_tcp_port()}", emulator_processes=True) as r:
        yield r


_seq = [0]


def inject(run: RigRun, arm: str, fault: wire.SimFaultName, **kw) -> None:
    """Put a SimFaultRequest on the arm's emulated bus."""
    _seq[0] += 1
    run.observer.session.put(
        wire.key(run.rig.name, arm, "sim", "fault"),
        wire.encode(wire.SimFaultRequest(seq=_seq[0], stamp_ns=time.time_ns(), arm=arm, fault=fault, **kw)),
    )


def pair(run: RigRun) -> wire.PairStatus:
    status = run.observer.status
    assert status is not None, "the coordinator has published no status yet"
    return status.pairs[0]


def engaged(run: RigRun) -> bool:
    """Teleop is on: the follower follows (no fault, no hold) and the pair is coupled."""
    f = run.observer.states.get("follower")
    return (
        f is not None and not f.fault and not f.holding and run.observer.status is not None and not pair(run).gated_off
    )


def latest(run: RigRun, name: str) -> Child:
    """The newest child process of that name (restarted ones come later in the list)."""
    return [c for _, c in run.launcher.children if c.name == name][-1]


def recover(run: RigRun, arm: str) -> None:
    run.observer.control(recover=[arm])
