"""The emulated bus's fault side channel (igbt/<rig>/<arm>/sim/fault) on a real Zenoh session."""

from __future__ import annotations

import time

import pytest

from agents import messages as wire
from agents.config import load_rig, shipped_config
from agents.dynamixel.table import HardwareError
from agents.sim.from_config import build_emulator
from agents.sim.serve_arm import ArmSideChannel
from agents.zenoh_session import ZenohConfig, open_session
from server.launcher import wait_for


@pytest.fixture
def channel():
    rig = load_rig(shipped_config("koch"))
    emu = build_emulator(rig, "follower", clock="manual").start()
    session = open_session(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))
    ch = ArmSideChannel(rig, "follower", emu, session)
    yield rig, emu, session, ch
    ch.close()
    session.close()
    emu.stop()


def _put(session, rig, seq: int, **fields) -> None:
    session.put(
        wire.key(rig.name, "follower", "sim", "fault"),
        wire.encode(wire.SimFaultRequest(seq=seq, stamp_ns=time.time_ns(), arm="follower", **fields)),
    )


def test_faults_put_over_zenoh_reach_the_emulator(channel):
    rig, emu, session, ch = channel
    _put(session, rig, 1, fault="overheat", dxl_id=3)
    assert wait_for(lambda: emu.read_register(3, "hardware_error_status") & HardwareError.OVERHEATING, 5)
    _put(session, rig, 2, fault="unplug")
    assert wait_for(lambda: emu.faults.unplugged, 5)
    _put(session, rig, 3, fault="replug")
    assert wait_for(lambda: not emu.faults.unplugged, 5)
    _put(session, rig, 4, fault="drop", count=3)
    assert wait_for(lambda: ch.faults_applied == 4, 5)


def test_bad_fault_requests_are_rejected_and_counted(channel):
    rig, emu, session, ch = channel
    with pytest.raises(ValueError, match="needs a dxl_id"):
        wire.SimFaultRequest(seq=1, stamp_ns=time.time_ns(), arm="follower", fault="overload")
    _put(session, rig, 1, fault="overload", dxl_id=99)  # no such servo on the bus
    session.put(wire.key(rig.name, "follower", "sim", "fault"), b"\x93junk")
    counts = ch._decoder.counts
    assert wait_for(lambda: counts["SimFaultRequest.bad_target"] == 1, 5)
    assert wait_for(lambda: counts["SimFaultRequest.malformed"] + counts["SimFaultRequest.invalid"] >= 1, 5)
    assert ch.faults_applied == 0
    assert all(emu.read_register(j.dxl_id, "hardware_error_status") == 0 for j in rig.arm("follower").bus.joints)


def test_faults_apply_is_the_one_dispatch_by_name() -> None:
    """Every SimFaultName does something through Faults.apply; a bad name or a missing ID is one error."""
    import typing

    from agents import messages as wire
    from agents.dynamixel.table import HardwareError
    from agents.errors import IgbtError
    from agents.sim.emulator import Emulator, ServoSpec

    with Emulator([ServoSpec(dxl_id=1, model="XM430-W350")], clock="manual") as emu:
        f = emu.faults
        f.apply("drop", 1, count=2)
        f.apply("corrupt", None, count=1)
        assert f.take_drop(1) and f.take_drop(1) and not f.take_drop(1) and f.take_corrupt(7)
        f.apply("unplug")
        assert f.unplugged
        f.apply("replug")
        assert not f.unplugged
        f.apply("freeze", 1)
        assert 1 in f.frozen
        f.apply("unfreeze", 1)
        assert not f.frozen
        f.apply("overheat", 1)
        assert emu.read_register(1, "hardware_error_status") & HardwareError.OVERHEATING
        f.apply("power_cycle")
        assert emu.read_register(1, "hardware_error_status") == 0
        for name in typing.get_args(wire.SimFaultName):
            if name in ("freeze", "unfreeze", "overload", "overheat", "electrical_shock"):
                with pytest.raises(IgbtError, match="needs the ID"):
                    f.apply(name, None)
        with pytest.raises(IgbtError, match="unknown fault 'melt'"):
            f.apply("melt", 1)
        with pytest.raises(IgbtError):
            f.apply("freeze", 9)  # no such servo
