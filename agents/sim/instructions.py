"""Protocol 2.0 instruction semantics of an emulated bus: who executes, who answers.

:func:`BusLogic.handle` takes one received instruction packet and returns the
answers in wire order, not yet framed, so the emulator can apply faults and wire
timing. Rules implemented (ROBOTIS e-Manual, Protocol 2.0):

- Ping is answered at every Status Return Level; a broadcast ping by every servo
  in ID order. Read-type instructions (Read, Sync/Bulk Read and their Fast forms)
  are answered at level >= 1, everything else only at level 2.
- Broadcast Write / Reg Write / Action / Reboot / Factory Reset / Clear and every
  Sync/Bulk Write are executed without any answer. Factory Reset to the broadcast
  ID with option 0xFF is ignored.
- A packet with a bad CRC addressed to one servo gets a CRC error (3) answer.
- Unknown instructions and Action without a Reg Write get an instruction error (2);
  a packet too short for its instruction a data length error (5).
- The error byte carries the alert bit 0x80 while Hardware Error Status is not 0.
- Fast Sync Read / Fast Bulk Read are ignored by a servo whose Firmware Version is
  below the model's ``fast_sync_read_min_firmware`` (as an older firmware would).
- ID and Baud Rate changes take effect after the answer (which has the old ID).
- Clear while the servo moves answers Result Fail (1) and changes nothing.

The conformance table (each rule, its e-Manual page, its test): docs/emulator.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from agents.dynamixel.table import STATUS_ALERT_BIT, StatusError
from agents.sim.physics import BusPhysics
from agents.sim.protocol import BROADCAST_ID, Inst, Packet
from agents.sim.servo import Servo

_READS = frozenset({Inst.READ, Inst.SYNC_READ, Inst.FAST_SYNC_READ, Inst.BULK_READ, Inst.FAST_BULK_READ})
_PRESENT_LO, _PRESENT_HI = 120, 147
_CLEAR_MULTI_TURN = bytes((0x01, 0x44, 0x58, 0x4C, 0x22))


@dataclass(slots=True)
class Reply:
    """One servo's answer: ``(error, params)``; ``fast`` groups it into a Fast Read packet."""

    k: int
    dxl_id: int
    error: int
    params: bytes
    fast: bool = False


@dataclass(slots=True)
class Outcome:
    replies: list[Reply] = field(default_factory=list)
    after: list = field(default_factory=list)
    """Callables to run once the answers are sent (ID/baud changes, resets)."""


class BusLogic:
    """Executes instructions on the servos of one bus."""

    def __init__(self, servos: list[Servo], physics: BusPhysics) -> None:
        self.servos = servos
        self.physics = physics

    # ---- helpers -------------------------------------------------------------------
    def _err(self, s: Servo, error: int) -> int:
        return error | (STATUS_ALERT_BIT if s.hardware_error else 0)

    def _answers(self, s: Servo, inst: int) -> bool:
        level = s.status_return_level
        if inst == Inst.PING:
            return True
        if inst in _READS:
            return level >= 1
        return level >= 2

    def _moving(self, k: int) -> bool:
        """Moving (122) is 1 or a profile is under way (Moving Status bit 1), as the servo reads now."""
        self.physics.publish(k)
        mem = self.servos[k].mem
        return bool(mem[122] or mem[123] & 0x02)

    def _has_fast(self, k: int) -> bool:
        """Fast Sync/Bulk Read exist from a firmware version on; older servos ignore them."""
        s = self.servos[k]
        return s.mem[6] >= s.model.fast_sync_read_min_firmware

    def _read(self, k: int, address: int, length: int) -> tuple[int, bytes]:
        s = self.servos[k]
        if (address < _PRESENT_HI and address + length > _PRESENT_LO) or address + length > 168:
            self.physics.publish(k)
        return s.read(address, length)

    def _write(self, k: int, address: int, data: bytes, out: Outcome | None = None) -> int:
        s = self.servos[k]
        err = s.check_write(address, data)
        if err:
            return err
        if out is not None and address <= 8 < address + len(data):
            # ID / Baud Rate change: apply after the answer went out with the old ID
            out.after.append(lambda: self._commit(k, address, data))
            return 0
        self._commit(k, address, data)
        return 0

    def _commit(self, k: int, address: int, data: bytes) -> None:
        lo, hi = self.servos[k].apply_write(address, data)
        self.physics.refresh(k, lo, hi)

    # ---- dispatch -------------------------------------------------------------------
    def handle(self, pkt: Packet, present: dict[int, int]) -> Outcome:
        """``present``: ID -> index of the servos that hear this packet (right baud, not frozen)."""
        out = Outcome()
        inst, dxl_id, p = pkt.inst, pkt.dxl_id, pkt.params
        if not pkt.crc_ok:
            hearer = present.get(dxl_id)
            if hearer is not None and self._answers(self.servos[hearer], inst):
                out.replies.append(Reply(hearer, dxl_id, self._err(self.servos[hearer], StatusError.CRC), b""))
            return out
        broadcast = dxl_id == BROADCAST_ID
        if inst == Inst.PING:
            pinged = sorted(present.items()) if broadcast else [(dxl_id, present[dxl_id])] if dxl_id in present else []
            for i, k in pinged:
                s = self.servos[k]
                mn = s.model.model_number
                out.replies.append(Reply(k, i, self._err(s, 0), bytes((mn & 0xFF, mn >> 8, s.mem[6]))))
            return out
        if inst in (
            Inst.SYNC_READ,
            Inst.FAST_SYNC_READ,
            Inst.SYNC_WRITE,
            Inst.BULK_READ,
            Inst.FAST_BULK_READ,
            Inst.BULK_WRITE,
        ):
            if broadcast:
                self._group(inst, p, present, out)
            return out
        targets = list(present.values()) if broadcast else [present[dxl_id]] if dxl_id in present else []
        for k in targets:
            s = self.servos[k]
            err, params = self._single(k, inst, p, broadcast, out)
            if not broadcast and self._answers(s, inst):
                out.replies.append(Reply(k, dxl_id, self._err(s, err), params))
        return out

    def _single(self, k: int, inst: int, p: bytes, broadcast: bool, out: Outcome) -> tuple[int, bytes]:
        s = self.servos[k]
        if inst == Inst.READ:
            if broadcast:
                return 0, b""
            if len(p) != 4:
                return StatusError.DATA_LENGTH, b""
            err, data = self._read(k, p[0] | p[1] << 8, p[2] | p[3] << 8)
            return err, (b"" if err else data)
        if inst in (Inst.WRITE, Inst.REG_WRITE):
            if len(p) < 3:
                return StatusError.DATA_LENGTH, b""
            address, data = p[0] | p[1] << 8, p[2:]
            if inst == Inst.WRITE:
                return self._write(k, address, data, out), b""
            err = s.check_write(address, data)
            if not err:
                s.registered = (address, data)
                s.set("registered_instruction", 1)
            return err, b""
        if inst == Inst.ACTION:
            if s.registered is None:
                return StatusError.INSTRUCTION, b""
            address, data = s.registered
            s.registered = None
            s.set("registered_instruction", 0)
            return self._write(k, address, data, out), b""
        if inst == Inst.FACTORY_RESET:
            if len(p) != 1:
                return StatusError.DATA_LENGTH, b""
            if p[0] not in (0xFF, 0x01, 0x02):
                return StatusError.DATA_RANGE, b""
            if broadcast and p[0] == 0xFF:
                return 0, b""
            out.after.append(lambda: self._factory_reset(k, p[0]))
            return 0, b""
        if inst == Inst.REBOOT:
            out.after.append(lambda: self.reboot(k))
            return 0, b""
        if inst == Inst.CLEAR:
            if p != _CLEAR_MULTI_TURN:
                return StatusError.DATA_RANGE, b""
            if self._moving(k):  # only applied while the servo is stopped
                return StatusError.RESULT_FAIL, b""
            self.physics.reset_turns(k)
            return 0, b""
        return StatusError.INSTRUCTION, b""

    def _factory_reset(self, k: int, option: int) -> None:
        self.servos[k].factory_reset(option)
        self.physics.hold_position(k)
        self.physics.refresh(k, 0, len(self.servos[k].mem))

    def reboot(self, k: int) -> None:
        """Restart servo ``k``: RAM to defaults, errors cleared, torque off, one turn."""
        self.servos[k].reboot()
        self.physics.reset_turns(k)
        self.physics.watchdog_tripped[k] = False
        self.physics.overload_s[k] = 0.0
        self.physics.hold_position(k)
        self.physics.refresh(k, 0, len(self.servos[k].mem))

    def _fast_filler(self, k: int, length: int) -> bytes:
        """The data of a Fast Read slot whose read failed: zeros, at most the control table's size
        (a length of 65535 would not fit in any status packet)."""
        return bytes(min(length, len(self.servos[k].mem)))

    def _group(self, inst: int, p: bytes, present: dict[int, int], out: Outcome) -> None:
        if inst in (Inst.SYNC_READ, Inst.FAST_SYNC_READ, Inst.SYNC_WRITE):
            if len(p) < 4:
                return
            address, length = p[0] | p[1] << 8, p[2] | p[3] << 8
            body = p[4:]
            if inst == Inst.SYNC_WRITE:
                step = 1 + length
                if length == 0 or len(body) % step:
                    return
                for j in range(0, len(body), step):
                    k = present.get(body[j])
                    if k is not None:
                        self._write(k, address, bytes(body[j + 1 : j + step]), out)
                return
            fast = inst == Inst.FAST_SYNC_READ
            for i in dict.fromkeys(body):  # a servo answers once, at its first place in the list
                k = present.get(i)
                if k is None or not self._answers(self.servos[k], inst) or (fast and not self._has_fast(k)):
                    continue
                err, data = self._read(k, address, length)
                out.replies.append(
                    Reply(
                        k,
                        i,
                        self._err(self.servos[k], err),
                        data if not err else self._fast_filler(k, length) if fast else b"",
                        fast,
                    )
                )
            return
        if inst in (Inst.BULK_READ, Inst.FAST_BULK_READ):
            if len(p) % 5:
                return
            fast = inst == Inst.FAST_BULK_READ
            seen: set[int] = set()
            for j in range(0, len(p), 5):
                i, address, length = p[j], p[j + 1] | p[j + 2] << 8, p[j + 3] | p[j + 4] << 8
                k = present.get(i)
                if (
                    k is None
                    or i in seen
                    or not self._answers(self.servos[k], inst)
                    or (fast and not self._has_fast(k))
                ):
                    continue
                seen.add(i)
                err, data = self._read(k, address, length)
                out.replies.append(
                    Reply(
                        k,
                        i,
                        self._err(self.servos[k], err),
                        data if not err else self._fast_filler(k, length) if fast else b"",
                        fast,
                    )
                )
            return
        # bulk write: [ID, addr L, addr H, len L, len H, data...]*
        j = 0
        while j + 5 <= len(p):
            i, address, length = p[j], p[j + 1] | p[j + 2] << 8, p[j + 3] | p[j + 4] << 8
            data = bytes(p[j + 5 : j + 5 + length])
            if len(data) != length:
                return
            k = present.get(i)
            if k is not None:
                self._write(k, address, data, out)
            j += 5 + length
