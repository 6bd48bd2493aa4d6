"""What is on a bus: ping IDs, read each motor's identity and state, find the baud rate that answers.

Shared by the bus driver's connect checks, ``igbt scan`` and ``igbt doctor``.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence

import msgspec

from agents.dynamixel import hardware_errors
from agents.dynamixel.config import BusConfig
from agents.dynamixel.errors import BaudRateError, MotorMismatchError
from agents.dynamixel.table import BAUD_RATES, MotorModel, model_by_number
from agents.dynamixel.transport import Transport
from agents.errors import IgbtError


class MotorInfo(msgspec.Struct, frozen=True):
    """Identity and state of one motor as read over the bus."""

    dxl_id: int
    model_number: int
    model: str | None  # table name, None when the model number is unknown
    firmware: int | None = None
    operating_mode: int | None = None
    torque_enabled: bool | None = None
    hardware_error: int | None = None
    return_delay_time: int | None = None
    baud_rate_value: int | None = None

    @property
    def hardware_error_text(self) -> str:
        if self.hardware_error is None:
            return "?"
        return hardware_errors.short_names(self.hardware_error)


def sdk_baud_rates() -> list[int]:
    """The Dynamixel baud rates dynamixel-sdk's port handler can set (4.5 Mbps it cannot)."""
    from dynamixel_sdk import PortHandler

    probe = PortHandler("/dev/null")
    return [bps for bps in BAUD_RATES.values() if probe.getCFlagBaud(bps) > 0]


def known_model(model_number: int) -> MotorModel | None:
    try:
        return model_by_number(model_number)
    except IgbtError:
        return None


def ping_ids(tx: Transport, ids: Iterable[int], retries: int = 0) -> dict[int, int]:
    """ID -> model number for every ID in ``ids`` that answers a ping."""
    found: dict[int, int] = {}
    for dxl_id in ids:
        model = tx.ping(dxl_id, retries=retries)
        if model is not None:
            found[dxl_id] = model
    return found


def broadcast_ping(tx: Transport) -> dict[int, int] | None:
    """ID -> model number from one broadcast ping; None when the bus does not support it."""
    try:
        data, result = tx.ph.broadcastPing(tx.port)
    except (IndexError, ValueError):
        return None
    if result != 0 and not data:
        return None
    return {dxl_id: int(v[0]) for dxl_id, v in data.items()}


def read_motor_info(tx: Transport, dxl_id: int, model_number: int) -> MotorInfo:
    """Read firmware, mode, torque, hardware error and return delay of one motor."""
    model = known_model(model_number)
    if model is None:
        firmware = tx.read(dxl_id, 6, 1, what="read Firmware Version")
        return MotorInfo(dxl_id=dxl_id, model_number=model_number, model=None, firmware=firmware)

    def get(name: str) -> int:
        r = model.reg(name)
        return tx.read(dxl_id, r.address, r.size, signed=r.signed, what=f"read {name}")

    return MotorInfo(
        dxl_id=dxl_id,
        model_number=model_number,
        model=model.name,
        firmware=get("firmware_version"),
        operating_mode=get("operating_mode"),
        torque_enabled=bool(get("torque_enable")),
        hardware_error=get("hardware_error_status"),
        return_delay_time=get("return_delay_time"),
        baud_rate_value=get("baud_rate"),
    )


def probe_baud_rates(tx: Transport, ids: Sequence[int], exclude_bps: int, max_ids: int = 3) -> dict[int, list[int]]:
    """Baud rate -> IDs answering there, trying every SDK rate except ``exclude_bps``.

    Pings at most ``max_ids`` of ``ids`` per rate to find a rate quickly, then every
    ID at a rate that answered. The port is left at ``exclude_bps`` afterwards.
    """
    answering: dict[int, list[int]] = {}
    try:
        for bps in sdk_baud_rates():
            if bps == exclude_bps:
                continue
            tx.port.setBaudRate(bps)
            # A late answer at the rate before must not pass for a motor at this one.
            time.sleep(tx.settle_s)
            tx.port.clearPort()
            if any(tx.ping(i, retries=0) is not None for i in list(ids)[:max_ids]):
                answering[bps] = sorted(ping_ids(tx, ids))
    finally:
        tx.port.setBaudRate(exclude_bps)
    return answering


def describe_answering(answering: dict[int, list[int]]) -> str:
    return "; ".join(f"IDs {ids} answer at {bps} bps" for bps, ids in sorted(answering.items()))


def _model_name(model_number: int) -> str:
    model = known_model(model_number)
    return model.name if model else f"model number {model_number}"


def check_motors(tx: Transport, cfg: BusConfig, models: Sequence[MotorModel], *, list_bus: bool = True) -> list[int]:
    """Ping every configured ID, check model numbers and firmware; the firmware per joint.

    Raises BaudRateError when nothing answers but motors answer at another rate,
    MotorMismatchError listing every missing/wrong motor and the port otherwise; with
    ``list_bus`` its message also lists what answers a broadcast ping (which takes about 0.8 s:
    a try that is to be repeated goes without).
    """
    ids = [j.dxl_id for j in cfg.joints]
    firmware = [0] * len(ids)
    found = {i: tx.ping(i, retries=cfg.ping_retries) for i in ids}
    missing = [i for i, m in found.items() if m is None]
    where = f"{cfg.port} at {cfg.baud_rate_bps} bps"
    if len(missing) == len(ids) and cfg.probe_other_baud_rates:
        answering = probe_baud_rates(tx, ids, cfg.baud_rate_bps)
        if answering:
            best = max(answering, key=lambda b: len(answering[b]))
            raise BaudRateError(
                f"no configured motor ({ids}) answers on {where}, but "
                f"{describe_answering(answering)}: set baud_rate_bps = {best} in the bus "
                f"config (or `--baud {best}`), or change the motors' Baud Rate register "
                "(address 8) with Dynamixel Wizard 2.0",
                cfg.port,
                cfg.baud_rate_bps,
                answering,
            )
    problems: list[str] = []
    wrong: list[int] = []
    for j, model in zip(cfg.joints, models):
        number = found[j.dxl_id]
        if number is None:
            problems.append(f"ID {j.dxl_id} (joint {j.name!r}, {model.name}) does not answer")
            continue
        if number != model.model_number:
            actual = known_model(number)
            name = actual.name if actual else "an unknown model"
            problems.append(
                f"ID {j.dxl_id} (joint {j.name!r}) is {name} (model number {number}), "
                f"the config says {model.name} ({model.model_number})"
            )
            wrong.append(j.dxl_id)
            continue
        fw = tx.read(j.dxl_id, model.reg("firmware_version").address, 1, what="read Firmware Version")
        firmware[ids.index(j.dxl_id)] = fw
        if j.min_firmware is not None and fw < j.min_firmware:
            problems.append(
                f"ID {j.dxl_id} (joint {j.name!r}) has firmware {fw}, the config "
                f"requires >= {j.min_firmware} (update it with Dynamixel Wizard 2.0)"
            )
            wrong.append(j.dxl_id)
    if problems:
        seen = broadcast_ping(tx) if list_bus else None
        if seen is None:
            seen = {i: m for i, m in found.items() if m is not None}
        on_bus = ", ".join(f"ID {i} ({_model_name(m)})" for i, m in sorted(seen.items())) or "nothing"
        raise MotorMismatchError(
            f"motors on {where} do not match the config: "
            + "; ".join(problems)
            + f". Answering on the bus: {on_bus}. "
            + (
                "This pty is an emulated bus: its `igbt emulate` serves the motors of the rig config "
                "and --arm it was started with; start it with this agent's"
                if tx.emulated
                else "Fix the joint IDs/models in the config or the motors' IDs (Dynamixel Wizard 2.0); "
                "check power and daisy-chain cables; list the bus with "
                f"`igbt scan --port {cfg.port} --baud {cfg.baud_rate_bps}`"
            ),
            cfg.port,
            missing,
            wrong,
        )
    return firmware
