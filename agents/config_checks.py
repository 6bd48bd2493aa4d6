"""Helpers of the rig-config checks: decode errors that name the key, URDF joints and limits.

:func:`agents.config.validate` and the checks beside it (agents/config.py) use these: a
msgspec decode error turned into the key, the value and the allowed range; a URDF's joint
names and limits; the rule that every joint states its limits. Every error names the file,
the key, the bad value and what is valid, like the rest of the config errors::

    configs/koch.toml: arms.follower.bus.joints[2].name: 'elbow' is not a joint of
    urdf/koch_follower.urdf; its joints are shoulder_pan, shoulder_lift, elbow_flex, ...

URDFs are read with the standard library's XML parser (joint names and types
only), so these checks are cheap and do not need pinocchio.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from functools import lru_cache
from pathlib import Path
from typing import Any

from agents.errors import ConfigError

__all__ = ["check_joint_limits_given", "describe_decode_error", "urdf_joint_limits", "urdf_joint_names"]

_CONSTRAINT = re.compile(r"^Expected `(float|int)` (>=|>|<=|<) \S+ - at `\$([^`]*)`$")
_SEGMENT = re.compile(r"\.([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]")


def _allowed_range(t: Any) -> str:
    """``(0, 5]``-style range of a msgspec.inspect FloatType / IntType's constraints."""
    lo = f"[{t.ge:g}" if t.ge is not None else f"({t.gt:g}" if t.gt is not None else "(-inf"
    hi = f"{t.le:g}]" if t.le is not None else f"{t.lt:g})" if t.lt is not None else "inf)"
    return f"{lo}, {hi}"


def _follow(path: str, struct: type, raw: Any) -> tuple[Any, Any]:
    """The msgspec.inspect type and the raw value at ``path`` (``.a.b[2].c``) under ``struct``;
    (None, None) where the path cannot be followed."""
    import msgspec.inspect as mi

    t: Any = mi.type_info(struct)
    value = raw
    for m in _SEGMENT.finditer(path):
        name, index = m.group(1), m.group(2)
        candidates = t.types if isinstance(t, mi.UnionType) else (t,)
        nxt = None
        for c in candidates:
            if name is not None and isinstance(c, mi.StructType):
                nxt = next((f.type for f in c.fields if f.encode_name == name), None)
            elif name is not None and isinstance(c, mi.DictType):
                nxt = c.value_type
            elif index is not None and isinstance(c, (mi.ListType, mi.VarTupleType)):
                nxt = c.item_type
            elif index is not None and isinstance(c, mi.TupleType) and int(index) < len(c.item_types):
                nxt = c.item_types[int(index)]
            if nxt is not None:
                break
        if nxt is None:
            return None, None
        t = nxt
        try:
            value = value[name] if name is not None else value[int(index)]
        except (KeyError, IndexError, TypeError):
            value = None
    if isinstance(t, mi.UnionType):
        t = next((c for c in t.types if isinstance(c, (mi.FloatType, mi.IntType))), t)
    return t, value


def describe_decode_error(exc: Exception, at: str, struct: type, raw: Any = None) -> str:
    """msgspec's message for a table decoded as ``struct`` at ``at`` (e.g. ``$.arms.leader``),
    with the location always given and, for an unknown key of that table, the valid keys.

    msgspec says ``Object contains unknown field `rate_khz``` with no location when the key is
    at the top of the table being converted; this adds `` - at `$.arms.leader```. For a value
    outside a field's range (``Expected `float` > 0.0 - at ...``) it adds the value found in
    ``raw`` (the table as decoded from TOML) and the field's whole allowed range::

        Expected `float` > 0.0 - at `$.arms.leader.ramp_speed_rad_s`; got -1, allowed range (0, 5]
    """
    msg = str(exc)
    m = _CONSTRAINT.match(msg)
    if m:
        import msgspec.inspect as mi

        t, value = _follow(m.group(3), struct, raw)
        if isinstance(t, (mi.FloatType, mi.IntType)):
            msg = f"{msg}; got {value!r}, allowed range {_allowed_range(t)}"
    if " - at `$" in msg:
        return msg.replace("`$", f"`{at}", 1) if at != "$" else msg
    msg = f"{msg} - at `{at}`"
    if re.match(r"Object contains unknown field `[^`]+`$", str(exc)):
        import msgspec

        valid = [f.encode_name for f in msgspec.structs.fields(struct)]
        msg += f"; valid keys there: {', '.join(valid)}"
    return msg


@lru_cache(maxsize=32)
def _urdf_joints(path: str, mtime_ns: int) -> tuple[str, ...]:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise ConfigError(
            f"{path}: not valid URDF XML ({exc}); check it with `check_urdf` from liburdfdom-tools"
        ) from None
    return tuple(
        j.get("name", "")
        for j in root.iter("joint")
        if j.get("type") not in ("fixed", "floating", "planar") and j.get("name")
    )


def urdf_joint_names(path: str | Path) -> list[str]:
    """The movable joints of a URDF file, in file order (cached by path and mtime)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"URDF file {str(p)!r} does not exist")
    return list(_urdf_joints(str(p), p.stat().st_mtime_ns))


@lru_cache(maxsize=32)
def _urdf_limits(path: str, mtime_ns: int) -> tuple[tuple[str, float | None, float | None], ...]:
    root = ET.parse(path).getroot()
    out = []
    for j in root.iter("joint"):
        if j.get("type") in ("fixed", "floating", "planar") or not j.get("name"):
            continue
        lim = j.find("limit")
        lo = lim.get("lower") if lim is not None and j.get("type") != "continuous" else None
        hi = lim.get("upper") if lim is not None and j.get("type") != "continuous" else None
        out.append((j.get("name", ""), None if lo is None else float(lo), None if hi is None else float(hi)))
    return tuple(out)


def urdf_joint_limits(path: str | Path) -> dict[str, tuple[float | None, float | None]]:
    """``{joint: (lower, upper)}`` of a URDF's movable joints (None where the URDF gives none)."""
    urdf_joint_names(path)  # the same errors for a missing or broken file
    p = Path(path)
    return {name: (lo, hi) for name, lo, hi in _urdf_limits(str(p), p.stat().st_mtime_ns)}


def check_joint_limits_given(where: str, arm_name: str, arm_table: Any) -> None:
    """Every joint of a rig file's arm states its position limits (``min_rad`` and ``max_rad``):
    a rig never falls back on JointConfig's +-pi default, which would let a ramp or a command
    cross the arm's real stops. ``arm_table`` is the arm's table as decoded from TOML."""
    bus = arm_table.get("bus") if isinstance(arm_table, dict) else None
    joints = bus.get("joints") if isinstance(bus, dict) else None
    if not isinstance(joints, list):
        return  # msgspec reports the missing or mistyped table
    for k, joint in enumerate(joints):
        if not isinstance(joint, dict):
            continue
        missing = [key for key in ("min_rad", "max_rad") if key not in joint]
        if missing:
            name = joint.get("name", "?")
            raise ConfigError(
                f"{where}: arms.{arm_name}.bus.joints[{k}]: joint {name!r} has no {' and no '.join(missing)}; "
                "every joint needs explicit position limits in radians (joint frame), e.g. "
                f'{{ name = "{name}", ..., min_rad = -2.5, max_rad = 2.5 }}: the range it can move without '
                "meeting a stop, inside its URDF's limits (docs/rigs.md)"
            )
