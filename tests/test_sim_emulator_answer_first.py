"""The realtime emulator answers before it runs its physics backlog (issue 14, item 5).

A starved emulator (a CPU hog beside it) has a backlog of physics steps due. The rule:
the serving loop starts no physics step while an instruction waits, whether on the pty
or read and not yet answered, nor while a stop waits (whatever the backlog, and whether
it built up while the bus was idle or behind a Sync Write that has no answer). One step
may start in the instant between its look at the pty and the instruction landing, so
``MAX_STEPS_WHILE_WAITING`` is 1 per instruction; the old loop ran up to max_catchup_s
(here about 100 steps) first. The physics clock is stalled on purpose (every step takes
1 ms of wall time for 0.5 ms of physics, so the backlog never runs out), and the test
counts steps, not time: no timing assertion here; the answer times under load are
measured in benchmarks/bench_emulator_answer.py.
"""

from __future__ import annotations

import select
import time

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite, PacketHandler
from sim_port import SimPort

from agents.sim.emulator import Emulator, ServoSpec

BAUD = 1_000_000
MAX_STEPS_WHILE_WAITING = 1


class StalledPhysics:
    """Makes each physics step slow (1 ms), and counts the steps that start while input waits
    (bytes on the pty or the stop pipe, or a packet read and not yet answered)."""

    def __init__(self, emu: Emulator) -> None:
        self.emu = emu
        self.steps = 0
        self.while_waiting = 0
        self.answers = 0
        port = emu._port
        assert port is not None  # the emulator has opened its pty
        self._fds = [port.master_fd, emu._wake_r]
        self._step = emu.physics.step
        self._write = port.write
        emu.physics.step = self.step  # type: ignore[method-assign]
        port.write = self.write  # type: ignore[method-assign]

    def step(self) -> None:
        self.steps += 1
        if self.emu._handling or select.select(self._fds, [], [], 0)[0]:
            self.while_waiting += 1
        time.sleep(0.001)
        self._step()

    def write(self, data: bytes) -> None:
        self._write(data)
        self.answers += 1

    def wait_answer(self, answers: int) -> None:
        """Until the answer after ``answers`` writes is out (a client that timed out still
        gets it, late)."""
        deadline = time.monotonic() + 2.0
        while self.answers <= answers and time.monotonic() < deadline:
            time.sleep(0.001)
        assert self.answers == answers + 1, "the emulator did not answer once"


@pytest.fixture
def stalled():
    with Emulator([ServoSpec(dxl_id=i) for i in (1, 2)], baud_rate_bps=BAUD) as emu:
        stall = StalledPhysics(emu)
        port = SimPort(emu.port_path)
        assert port.openPort() and port.setBaudRate(BAUD)
        deadline = time.monotonic() + 5.0
        while emu.stats["skipped_steps"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)  # the backlog reaches max_catchup_s and stays there
        assert emu.stats["skipped_steps"] > 0, "the stalled physics never fell behind"
        yield emu, stall, port
        port.closePort()


def test_an_instruction_on_an_idle_bus_is_answered_before_the_backlog(stalled) -> None:
    emu, stall, port = stalled
    ph = PacketHandler(2.0)
    for k in range(20):
        waiting, answers = stall.while_waiting, stall.answers
        model, res, _ = ph.ping(port, 1 + k % 2)
        stall.wait_answer(answers)
        n = stall.while_waiting - waiting
        assert n <= MAX_STEPS_WHILE_WAITING, f"{n} physics steps started while a Ping waited for its answer"
        assert res == COMM_SUCCESS and model == 1020
        time.sleep(0.003)  # idle: the loop is back in its catch-up
    assert sum(emu.answer_time_counts) >= 20 and emu.answer_time_s(0.5) is not None
    steps = stall.steps
    time.sleep(0.05)
    assert stall.steps > steps, "the physics stopped running between packets"


def test_a_read_behind_a_sync_write_is_answered_before_the_backlog(stalled) -> None:
    _, stall, port = stalled
    ph = PacketHandler(2.0)
    sw = GroupSyncWrite(port, ph, 116, 4)  # Goal Position: no answer, then a Read
    for i in (1, 2):
        sw.addParam(i, (2048).to_bytes(4, "little"))
    for _ in range(20):
        waiting, answers = stall.while_waiting, stall.answers
        assert sw.txPacket() == COMM_SUCCESS
        goal, res, _ = ph.read4ByteTxRx(port, 2, 116)
        stall.wait_answer(answers)
        n = stall.while_waiting - waiting
        assert n <= 2 * MAX_STEPS_WHILE_WAITING, (
            f"{n} physics steps started while a Sync Write + Read waited for the Read's answer"
        )
        assert res == COMM_SUCCESS and goal == 2048
        time.sleep(0.003)


def test_a_stop_does_not_wait_for_the_backlog() -> None:
    emu = Emulator([ServoSpec(dxl_id=1)], baud_rate_bps=BAUD).start()
    stall = StalledPhysics(emu)
    time.sleep(0.1)
    assert stall.steps > 20
    emu.stop()
    assert stall.while_waiting <= MAX_STEPS_WHILE_WAITING
