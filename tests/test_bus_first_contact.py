"""The bus driver's first contact (``connect(patience_s=...)``, what `igbt agent` uses) against the
emulator on a real pty: a slow bus (frozen at first, then answering late; garbled answers) is tried
again until it answers; a silent one, a missing port and wrong motor IDs fail soon, each saying so.

Issue 13: `igbt demo` failed to start about 4 times in 10 on a loaded machine ("status packet of
the wrong length" at the agents' first reads): the emulator answered after the answer window.
"""

from __future__ import annotations

import threading
import time

import pytest

from agents.dynamixel.bus import DynamixelBus
from agents.dynamixel.config import BusConfig, JointConfig
from agents.dynamixel.errors import BaudRateError, MotorMismatchError, PortNotFoundError
from agents.dynamixel.modes import OperatingMode
from agents.errors import IgbtError
from agents.sim.emulator import Emulator, ServoSpec

pytestmark = pytest.mark.slow  # real processes or long simulations: not in make test-fast

XM = "XM430-W350"


def _emu(ids=(1, 2), baud=57600) -> Emulator:
    return Emulator(
        [ServoSpec(dxl_id=i, model=XM, joint_index=k) for k, i in enumerate(ids)], world=None, baud_rate_bps=baud
    )


def _config(port: str, ids=(1, 2), **kw) -> BusConfig:
    return BusConfig(port=port, joints=tuple(JointConfig(name=f"j{i}", dxl_id=i, model=XM) for i in ids), **kw)


class _Freeze:
    """The emulator answers nothing (its serving thread waits for its lock, as a process starved
    of CPU would) until :meth:`release`, then answers everything queued meanwhile, late. Released
    by the test's own events, not after a time: a loaded machine cannot make it flaky."""

    def __init__(self, emu: Emulator) -> None:
        self._release = threading.Event()
        held = threading.Event()

        def hold() -> None:
            with emu.locked():
                held.set()
                self._release.wait(60)

        self._t = threading.Thread(target=hold, daemon=True)
        self._t.start()
        assert held.wait(10)

    def release(self, *_: object) -> None:
        self._release.set()

    def join(self) -> None:
        self.release()
        self._t.join(10)


def test_a_bus_frozen_at_first_then_answering_late_fails_a_plain_connect_and_passes_first_contact():
    with _emu() as emu:
        # The way it was found: the first exchanges get no answer in time, then late answers.
        frozen = _Freeze(emu)
        with pytest.raises(IgbtError):
            DynamixelBus(_config(emu.port_path, probe_other_baud_rates=False)).connect()
        frozen.join()
    with _emu() as emu:
        frozen = _Freeze(emu)
        lines: list[str] = []
        bus = DynamixelBus(_config(emu.port_path))
        bus.connect(patience_s=60.0, log=lambda line: (lines.append(line), frozen.release()))
        frozen.join()
        try:
            assert bus.connected
            assert len(lines) >= 2 and "answered at try" in lines[-1], lines  # it did take retries
            assert bus.read().q_rad.shape == (2,)  # and the bus works normally afterwards
            # The widened answer window was for the first contact only.
            assert bus._port.extra_timeout_ms == pytest.approx(40.0)
        finally:
            bus.close()


def test_garbled_answers_at_first_are_retried():
    with _emu() as emu:
        emu.faults.corrupt_next(6)  # bad CRCs: more than a plain connect's ping retries take (3 per ID)
        lines: list[str] = []
        bus = DynamixelBus(_config(emu.port_path))
        bus.connect(patience_s=30.0, log=lines.append)
        try:
            assert bus.connected and emu.faults.corrupted == 6
            assert any("slow to answer" in line for line in lines), lines
        finally:
            bus.close()


def test_a_silent_bus_is_called_missing_after_the_silent_window_not_the_whole_patience():
    with _emu() as emu:
        emu.faults.unplug()
        bus = DynamixelBus(_config(emu.port_path, probe_other_baud_rates=False))
        t0 = time.monotonic()
        with pytest.raises(MotorMismatchError, match=f"nothing at all answers on {emu.port_path}") as exc:
            bus.connect(patience_s=120.0, silent_s=1.0)
        assert time.monotonic() - t0 < 60.0, "a silent bus waited for the whole patience"
        assert exc.value.missing == [1, 2]
        assert not bus.connected


def test_a_silent_bus_at_the_configured_rate_finds_the_rate_that_answers():
    with _emu(baud=1_000_000) as emu, pytest.raises(BaudRateError, match="baud_rate_bps = 1000000"):
        DynamixelBus(_config(emu.port_path)).connect(patience_s=120.0, silent_s=0.5)


def test_wrong_motor_ids_are_named_with_the_port_without_waiting_for_the_patience():
    with _emu(ids=(1, 2)) as emu:
        t0 = time.monotonic()
        with pytest.raises(MotorMismatchError) as exc:
            DynamixelBus(_config(emu.port_path, ids=(1, 3))).connect(patience_s=120.0)
        assert time.monotonic() - t0 < 60.0, "wrong IDs waited for the whole patience"
        assert exc.value.missing == [3]
        assert "ID 3" in str(exc.value) and emu.port_path in str(exc.value)


def test_no_such_port_fails_at_once(tmp_path):
    with pytest.raises(PortNotFoundError, match="does not exist"):
        DynamixelBus(_config(str(tmp_path / "ttyUSB9"))).connect(patience_s=120.0)


def test_a_motor_of_another_model_is_named_and_a_late_answer_taken_for_one_is_not():
    with Emulator([ServoSpec(dxl_id=1, model="XL430-W250", joint_index=0)], world=None) as emu:
        with pytest.raises(MotorMismatchError, match=r"ID 1 .* is XL430-W250") as exc:
            DynamixelBus(_config(emu.port_path, ids=(1,))).connect(patience_s=120.0)
        assert exc.value.wrong == [1]
    # The way it was found under load: a read's late answer arrives while the next try pings, and
    # its first data bytes read as a "model number". Two clean tries must agree before that counts.
    with _emu(ids=(1,)) as emu:
        frozen = _Freeze(emu)
        bus = DynamixelBus(_config(emu.port_path, ids=(1,)))
        bus.connect(patience_s=60.0, log=frozen.release)
        frozen.join()
        try:
            assert bus.connected
        finally:
            bus.close()


def test_the_arming_after_the_first_contact_goes_through_a_bus_that_turns_slow():
    with _emu() as emu:
        bus = DynamixelBus(_config(emu.port_path))
        bus.connect(patience_s=30.0)
        try:
            frozen = _Freeze(emu)
            with pytest.raises(IgbtError):  # the way it failed: retries inside one call are not enough
                bus.set_operating_mode(OperatingMode.CURRENT_BASED_POSITION)
            frozen.join()
            bus.patiently("drain", bus.read, patience_s=60.0)  # the late answers of that call pass
            frozen = _Freeze(emu)
            lines: list[str] = []
            bus.patiently(
                "arming",
                lambda: bus.set_operating_mode(OperatingMode.CURRENT_BASED_POSITION),
                patience_s=60.0,
                log=lambda line: (lines.append(line), frozen.release()),
            )
            frozen.join()
            assert lines and all(line.startswith("arming on a slow bus") for line in lines), lines
            assert emu.read_register(1, "operating_mode") == OperatingMode.CURRENT_BASED_POSITION
            assert emu.read_register(1, "torque_enable") == 1
            assert bus._port.extra_timeout_ms == pytest.approx(40.0)  # the port's own window again
        finally:
            bus.close()
