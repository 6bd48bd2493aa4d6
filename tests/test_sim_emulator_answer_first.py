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

That is the rule where the world steps in Python (the URDF arms). Where it is in C too
(``BusPhysics.batches``: the default link world, the single link), the steps due run in one
compiled call of about 0.4 us a step: up to ``_PRE_REPLY_BATCH_STEPS`` before the answer, the rest
after it in calls of ``_BATCH_STEPS`` with a look at the pty between two. There the rule counts
calls: at most two start while an instruction waits (the one before its answer, and one that
may start in the instant before it lands), never the backlog.
"""

from __future__ import annotations

import select
import time

import pytest
from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite, PacketHandler
from sim_port import SimPort

from agents.sim import emulator as emulator_module
from agents.sim.emulator import Emulator, ServoSpec
from agents.sim.physics import LinkWorld

BAUD = 1_000_000
MAX_STEPS_WHILE_WAITING = 1
"""Per instruction, where the world steps in Python: steps; where it is in C: compiled calls (2)."""


class PythonWorld(LinkWorld):
    """The default link world, stepped in Python between the compiled halves (as the URDF arms)."""


def _world(kind: str, n: int):
    return PythonWorld(n) if kind == "python" else None  # None: the default LinkWorld, in C


class StalledPhysics:
    """Makes each physics step slow (1 ms), and counts the steps that start while input waits
    (bytes on the pty or the stop pipe, or a packet read and not yet answered)."""

    def __init__(self, emu: Emulator) -> None:
        self.emu = emu
        self.steps = 0
        self.while_waiting = 0  # steps (a world in Python) or compiled calls (a world in C)
        self.steps_while_waiting = 0
        self.answers = 0
        self.batches = emu.physics.batches
        port = emu._port
        assert port is not None  # the emulator has opened its pty
        self._fds = [port.master_fd, emu._wake_r]
        self._step, self._advance = emu.physics.step, emu.physics.advance
        self._write = port.write
        emu.physics.step = self.step  # type: ignore[method-assign]
        emu.physics.advance = self.advance  # type: ignore[method-assign]
        port.write = self.write  # type: ignore[method-assign]

    def step(self) -> None:
        self._stalled(1)
        self._step()

    def advance(self, n: int) -> None:
        assert self.batches, "advance() is for a world in C; a world in Python steps one by one"
        assert n <= max(emulator_module._PRE_REPLY_BATCH_STEPS, emulator_module._BATCH_STEPS), n
        self._stalled(n)
        self._advance(n)

    def _stalled(self, n: int) -> None:
        """One call of ``n`` steps: 1 ms of wall time a step (a stalled machine)."""
        self.steps += n
        if self.emu._handling or select.select(self._fds, [], [], 0)[0]:
            self.while_waiting += 1
            self.steps_while_waiting += n
        time.sleep(0.001 * n)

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


@pytest.fixture(params=["python", "c"], ids=["world in Python", "world in C"])
def stalled(request, monkeypatch):
    # Stalled, a compiled call of n steps takes n ms here: calls of 4 keep the answers within
    # the client's timeout (the rule counts calls, not their size).
    monkeypatch.setattr(emulator_module, "_PRE_REPLY_BATCH_STEPS", 4)
    monkeypatch.setattr(emulator_module, "_BATCH_STEPS", 4)
    with Emulator([ServoSpec(dxl_id=i) for i in (1, 2)], _world(request.param, 2), baud_rate_bps=BAUD) as emu:
        assert emu.physics.batches == (request.param == "c")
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
        limit = 2 * MAX_STEPS_WHILE_WAITING if stall.batches else MAX_STEPS_WHILE_WAITING
        assert n <= limit, f"{n} physics steps (calls) started while a Ping waited for its answer"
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
        assert n <= (4 if stall.batches else 2) * MAX_STEPS_WHILE_WAITING, (
            f"{n} physics steps started while a Sync Write + Read waited for the Read's answer"
        )
        assert res == COMM_SUCCESS and goal == 2048
        time.sleep(0.003)


@pytest.mark.parametrize("world", ["python", "c"])
def test_a_stop_does_not_wait_for_the_backlog(world: str) -> None:
    emu = Emulator([ServoSpec(dxl_id=1)], _world(world, 1), baud_rate_bps=BAUD).start()
    stall = StalledPhysics(emu)
    time.sleep(0.1)
    assert stall.steps > 20
    emu.stop()
    assert stall.while_waiting <= MAX_STEPS_WHILE_WAITING


def test_a_world_in_c_answers_with_the_physics_of_now_and_wakes_only_for_packets() -> None:
    """Unstalled, a world in C runs the steps due before each answer (at most a few), and an idle
    bus runs its physics without a wake per edge step: it still keeps up with the wall clock."""
    with Emulator([ServoSpec(dxl_id=1)], baud_rate_bps=BAUD) as emu:
        assert emu.physics.batches
        port = SimPort(emu.port_path)
        assert port.openPort() and port.setBaudRate(BAUD)
        ph = PacketHandler(2.0)
        calls = []
        advance = emu.physics.advance

        def counted(n: int) -> None:
            calls.append(n)
            advance(n)

        emu.physics.advance = counted  # type: ignore[method-assign]
        wall0, physics0 = time.monotonic(), emu.physics.t_s
        for _ in range(20):
            _, res, _ = ph.ping(port, 1)
            assert res == COMM_SUCCESS
            time.sleep(0.004)
        time.sleep(0.1)
        port.closePort()
        ran_s, wall_s = emu.physics.t_s - physics0, time.monotonic() - wall0
        assert calls, "no batch of steps ran"
        assert max(calls) <= max(emulator_module._PRE_REPLY_BATCH_STEPS, emulator_module._BATCH_STEPS)
        assert sum(calls) / len(calls) > 1.5, f"the steps ran one call each: {calls[:20]}"
        assert ran_s > 0.5 * wall_s, f"the physics ran {ran_s:.3f} s in {wall_s:.3f} s of wall time"
