"""dynamixel-sdk's Easy SDK (``dynamixel_easy_sdk``) drives the emulated Koch follower and XM430 buses.

An outside client, not our driver: its ``Connector`` / ``Motor`` / ``GroupExecutor`` on the ptys
of real `igbt emulate` processes (configs/koch.toml and configs/xm430_pair.toml, follower arms),
from the factory state the emulator boots in: ping and broadcast ping, the model numbers and the
Easy SDK's control tables for them, torque on without a goal (the servos must stay where they
are), goal positions tracked (one motor at a time and through the group executor's Sync and
Bulk Write / Read), present values, Current-based Position mode on the Koch gripper, torque off.

The only change to the SDK: its PortHandler waits longer for each answer (tests/support/emulated_bus.py,
PatientPort), so a busy 2-core machine does not drop answers.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import dynamixel_easy_sdk.connector
import pytest
from dynamixel_easy_sdk import (
    Connector,
    DxlRuntimeError,
    Motor,
    OperatingMode,
)
from emulated_bus import KOCH, XM430, PatientPort, emulated_bus, rig_config

pytestmark = pytest.mark.slow  # real processes or long simulations: not in make test-fast

RAD_PER_TICK = 2 * math.pi / 4096
HOLD_TICKS = 5  # "no movement" after torque-on without a goal
TRACK_TICKS = 20  # how close a goal must be reached (1.8 deg; factory gains, P only on the XL330s)
TRACK_S = 10.0  # how long a goal may take (the check is on position, not on time; a starved
# emulator steps its physics late, so give it room)

KOCH_MODELS = {
    1: (1060, "xl430_w250.model"),
    2: (1060, "xl430_w250.model"),
    3: (1200, "xl330_m288.model"),
    4: (1200, "xl330_m288.model"),
    5: (1200, "xl330_m288.model"),
    6: (1200, "xl330_m288.model"),
}
#: Moves from the start pose, in ticks, one per joint (the gripper opens: its jaw turns negative).
KOCH_MOVES = {1: 250, 2: -120, 3: 120, 4: -120, 5: -300, 6: -600}


class Bus:
    def __init__(self, connector: Connector, motors: list[Motor], q0_ticks: dict[int, int]) -> None:
        self.connector, self.motors, self.q0_ticks = connector, motors, q0_ticks
        self.by_id = {m.id: m for m in motors}

    def positions(self) -> dict[int, int]:
        """Present Position of every motor, through the group executor (a Sync Read)."""
        ex = self.connector.createGroupExecutor()
        for m in self.motors:
            ex.addCmd(m.stageGetPresentPosition())
        values = ex.executeRead()
        assert None not in values, f"Sync Read left motors out: {values}"
        return dict(zip(sorted(self.by_id), values, strict=True))

    def settle(self, timeout_s: float = 5.0) -> dict[int, int]:
        prev = self.positions()
        deadline = time.monotonic() + timeout_s
        while True:
            time.sleep(0.2)
            now = self.positions()
            if all(abs(now[i] - prev[i]) <= 2 for i in now) or time.monotonic() > deadline:
                return now
            prev = now

    def track(self, goals: dict[int, int]) -> dict[int, int]:
        """Present positions once every goal is within TRACK_TICKS (or after TRACK_S): the errors."""
        end = time.monotonic() + TRACK_S
        while True:
            pos = self.positions()
            err = {i: pos[i] - g for i, g in goals.items()}
            if all(abs(e) <= TRACK_TICKS for e in err.values()) or time.monotonic() > end:
                return err
            time.sleep(0.02)

    def goal_current(self, m: Motor) -> int:
        item = m.control_table["Goal Current"]
        return self.connector.read2ByteData(m.id, item.address)


@pytest.fixture(scope="module")
def easy_sdk_timeout_margin() -> Iterator[None]:
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(dynamixel_easy_sdk.connector, "PortHandler", PatientPort)
        yield


def open_bus(link: str, config: Path, q0_rad: list[float]) -> Bus:
    baud = rig_config(config)["arms"]["follower"]["bus"]["baud_rate_bps"]
    connector = Connector(link, baud)
    motors = connector.createAllMotors()
    # Factory state: Homing Offset 0, so the start pose is tick 2048 + q / (rad per tick).
    return Bus(connector, motors, {m.id: round(2048 + q / RAD_PER_TICK) for m, q in zip(motors, q0_rad, strict=True)})


@pytest.fixture(scope="module")
def koch(tmp_path_factory: pytest.TempPathFactory, easy_sdk_timeout_margin: None) -> Iterator[Bus]:
    q0 = rig_config(KOCH)["arms"]["follower"]["sim"]["urdf_arm"]["q0_rad"]
    with emulated_bus(KOCH, "follower", tmp_path_factory.mktemp("easy-koch") / "koch") as link:
        bus = open_bus(link, KOCH, q0)
        yield bus
        bus.connector.closePort()


@pytest.fixture(scope="module")
def xm430(tmp_path_factory: pytest.TempPathFactory, easy_sdk_timeout_margin: None) -> Iterator[Bus]:
    with emulated_bus(XM430, "follower", tmp_path_factory.mktemp("easy-xm430") / "xm430") as link:
        bus = open_bus(link, XM430, [0.0])
        yield bus
        bus.connector.closePort()


def hold_check(bus: Bus) -> None:
    """Torque off, wait for the arm to come to rest, torque on (group Sync Write), no goal: watch."""
    for m in bus.motors:
        m.disableTorque()
    before = bus.settle()
    ex = bus.connector.createGroupExecutor()
    for m in bus.motors:
        ex.addCmd(m.stageEnableTorque())
    ex.executeWrite()
    assert [m.isTorqueOn() for m in bus.motors] == [1] * len(bus.motors)
    worst = dict.fromkeys(before, 0)
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        pos = bus.positions()
        worst = {i: max(worst[i], abs(pos[i] - before[i])) for i in pos}
        time.sleep(0.05)
    moved = {i: d for i, d in worst.items() if d > HOLD_TICKS}
    assert not moved, (
        f"torque-on without a goal moved IDs {moved} (ticks from {before}, now {pos}); a real servo holds where it is"
    )


# ------------------------------------------------------------------------------ Koch follower


def test_koch_ping_and_models(koch: Bus) -> None:
    assert sorted(koch.connector.broadcastPing()) == [1, 2, 3, 4, 5, 6]
    assert {m.id: (m.model_number, m.model_name) for m in koch.motors} == KOCH_MODELS
    assert [m.ping() for m in koch.motors] == [KOCH_MODELS[m.id][0] for m in koch.motors]
    assert [m.getOperatingMode() for m in koch.motors] == [OperatingMode.POSITION] * 6  # factory
    with pytest.raises(DxlRuntimeError):
        koch.connector.ping(7)


def test_koch_torque_on_holds_position(koch: Bus) -> None:
    hold_check(koch)


def test_koch_goal_position_one_by_one(koch: Bus) -> None:
    # The torque-off arm sagged under gravity; first its start pose (forearm up, gravity about
    # zero; the gripper closed), each motor by its own Write.
    for m in koch.motors:
        m.setGoalPosition(koch.q0_ticks[m.id])
    err = koch.track(koch.q0_ticks)
    assert all(abs(e) <= TRACK_TICKS for e in err.values()), f"ticks off the start pose {koch.q0_ticks}: {err}"


def test_koch_group_executor_sync_and_bulk(koch: Bus) -> None:
    goals = {i: koch.q0_ticks[i] + d for i, d in KOCH_MOVES.items()}
    ex = koch.connector.createGroupExecutor()
    for m in koch.motors:  # same address and length: a Sync Write
        ex.addCmd(m.stageSetGoalPosition(goals[m.id]))
    ex.executeWrite()
    err = koch.track(goals)
    assert all(abs(e) <= TRACK_TICKS for e in err.values()), f"ticks off {goals}: {err}"
    # Different items: a Bulk Write (back to the start pose, LED on 1) and a Bulk Read.
    ex = koch.connector.createGroupExecutor()
    for m in koch.motors[:5]:
        ex.addCmd(m.stageSetGoalPosition(koch.q0_ticks[m.id]))
    ex.addCmd(koch.by_id[6].stageLEDOn())
    ex.executeWrite()
    assert koch.by_id[6].isLEDOn() == 1
    goals = {**{i: koch.q0_ticks[i] for i in range(1, 6)}, 6: goals[6]}
    err = koch.track(goals)
    assert all(abs(e) <= TRACK_TICKS for e in err.values()), f"ticks off {goals}: {err}"
    ex = koch.connector.createGroupExecutor()
    ex.addCmd(koch.by_id[1].stageGetPresentPosition())
    ex.addCmd(koch.by_id[3].stageGetPresentVelocity())
    ex.addCmd(koch.by_id[6].stageIsLEDOn())
    pos1, vel3, led6 = ex.executeRead()
    assert abs(pos1 - koch.q0_ticks[1]) <= TRACK_TICKS and abs(vel3) <= 5 and led6 == 1


def test_koch_present_values(koch: Bus) -> None:
    koch.settle()
    for m in koch.motors:  # at rest on the start pose (gravity about zero there)
        assert abs(m.getPresentVelocity()) <= 5, m.id
        assert abs(m.getPresentPWM()) <= m.getPWMLimit(), m.id
        assert m.getMinPositionLimit() == 0 and m.getMaxPositionLimit() == 4095
    for m in koch.motors[2:]:  # XL330-M288s sense current; the XL430-W250s have no such item
        assert abs(m.getPresentCurrent()) <= m.getCurrentLimit(), m.id
    with pytest.raises(DxlRuntimeError):
        koch.by_id[1].getPresentCurrent()


def test_koch_gripper_current_based_position(koch: Bus) -> None:
    # LeRobot runs the Koch gripper so. Changing Operating Mode resets Goal Current to Current
    # Limit (e-Manual, Operating Mode), so Goal Position alone moves it.
    grip = koch.by_id[6]
    grip.disableTorque()
    grip.setOperatingMode(OperatingMode.CURRENT_BASED_POSITION)
    assert grip.getOperatingMode() == OperatingMode.CURRENT_BASED_POSITION
    assert koch.goal_current(grip) == grip.getCurrentLimit()
    before = grip.getPresentPosition()
    grip.enableTorque()
    time.sleep(0.3)
    assert abs(grip.getPresentPosition() - before) <= HOLD_TICKS
    goal = koch.q0_ticks[6] - 800
    grip.setGoalPosition(goal)
    err = koch.track({6: goal})
    assert abs(err[6]) <= TRACK_TICKS, f"gripper {err[6]} ticks off {goal} (Goal Current {koch.goal_current(grip)})"


def test_koch_torque_off(koch: Bus) -> None:
    ex = koch.connector.createGroupExecutor()
    for m in koch.motors:
        ex.addCmd(m.stageDisableTorque())
    ex.executeWrite()
    assert [m.isTorqueOn() for m in koch.motors] == [0] * 6


# ------------------------------------------------------------------------------- XM430-W350


def test_xm430_ping_and_model(xm430: Bus) -> None:
    assert sorted(xm430.connector.broadcastPing()) == [1]
    (m,) = xm430.motors
    assert (m.id, m.model_number, m.model_name, m.ping()) == (1, 1020, "xm430_w350.model", 1020)
    assert m.getOperatingMode() == OperatingMode.POSITION


def test_xm430_torque_on_holds_position(xm430: Bus) -> None:
    hold_check(xm430)


def test_xm430_goal_position_and_present_values(xm430: Bus) -> None:
    (m,) = xm430.motors
    start = m.getPresentPosition()
    goal = start - 600  # 0.92 rad toward negative, away from the obstacle at +0.8 rad
    m.setGoalPosition(goal)
    velocities = []
    end = time.monotonic() + TRACK_S
    while time.monotonic() < end and abs(m.getPresentPosition() - goal) > TRACK_TICKS:
        velocities.append(m.getPresentVelocity())
    assert abs(m.getPresentPosition() - goal) <= TRACK_TICKS
    assert velocities and min(velocities) < 0, f"Present Velocity never went negative: {velocities}"
    ex = xm430.connector.createGroupExecutor()
    ex.addCmd(m.stageSetGoalPosition(start))
    ex.executeWrite()
    assert abs(xm430.track({1: start})[1]) <= TRACK_TICKS
    xm430.settle()
    ex = xm430.connector.createGroupExecutor()
    ex.addCmd(m.stageGetPresentPosition())
    (pos,) = ex.executeRead()
    assert abs(pos - start) <= TRACK_TICKS
    assert abs(m.getPresentVelocity()) <= 5 and abs(m.getPresentCurrent()) <= m.getCurrentLimit()
    assert abs(m.getPresentPWM()) <= m.getPWMLimit()


def test_xm430_torque_off(xm430: Bus) -> None:
    (m,) = xm430.motors
    m.disableTorque()
    assert m.isTorqueOn() == 0
