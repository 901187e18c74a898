"""The simulated autopilot's parameter table and the MAVLink parameter-value encodings.

PX4 carries integer parameters bit-for-bit inside PARAM_VALUE's float ("bytewise"); ArduPilot casts them.
"""

from __future__ import annotations

import math
import struct
import threading
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from flight.sim.personality import ParamSpec

_INT_RANGES: dict[int, tuple[int, int]] = {
    mav.MAV_PARAM_TYPE_UINT8: (0, 255),
    mav.MAV_PARAM_TYPE_INT8: (-128, 127),
    mav.MAV_PARAM_TYPE_UINT16: (0, 65535),
    mav.MAV_PARAM_TYPE_INT16: (-32768, 32767),
    mav.MAV_PARAM_TYPE_UINT32: (0, 2**32 - 1),
    mav.MAV_PARAM_TYPE_INT32: (-(2**31), 2**31 - 1),
}
_FLOAT_TYPES = (mav.MAV_PARAM_TYPE_REAL32, mav.MAV_PARAM_TYPE_REAL64)


def encode_value(value: float, param_type: int, bytewise: bool) -> float:
    """The float that goes into PARAM_VALUE.param_value for a parameter of `param_type`."""
    if param_type in _FLOAT_TYPES or not bytewise:
        return float(value)
    raw = int(value)
    fmt = {
        mav.MAV_PARAM_TYPE_UINT8: "<B3x",
        mav.MAV_PARAM_TYPE_INT8: "<b3x",
        mav.MAV_PARAM_TYPE_UINT16: "<H2x",
        mav.MAV_PARAM_TYPE_INT16: "<h2x",
        mav.MAV_PARAM_TYPE_UINT32: "<I",
        mav.MAV_PARAM_TYPE_INT32: "<i",
    }[param_type]
    return struct.unpack("<f", struct.pack(fmt, raw))[0]


def decode_value(wire: float, param_type: int, bytewise: bool) -> float:
    """Inverse of encode_value: the parameter's value from PARAM_SET.param_value."""
    if param_type in _FLOAT_TYPES or not bytewise:
        return float(wire)
    packed = struct.pack("<f", wire)
    fmt = {
        mav.MAV_PARAM_TYPE_UINT8: "<B3x",
        mav.MAV_PARAM_TYPE_INT8: "<b3x",
        mav.MAV_PARAM_TYPE_UINT16: "<H2x",
        mav.MAV_PARAM_TYPE_INT16: "<h2x",
        mav.MAV_PARAM_TYPE_UINT32: "<I",
        mav.MAV_PARAM_TYPE_INT32: "<i",
    }[param_type]
    return float(struct.unpack(fmt, packed)[0])


@dataclass(frozen=True)
class ParamEntry:
    name: str
    param_type: int
    value: float
    index: int


class ParamStore:
    """Thread-safe name -> value table, in declaration order (PARAM_VALUE.param_index is the position)."""

    def __init__(self, specs: tuple[ParamSpec, ...], bytewise: bool) -> None:
        self._bytewise = bytewise
        self._lock = threading.Lock()
        self._order = [s.name for s in specs]
        self._types = {s.name: s.param_type for s in specs}
        self._values = {s.name: s.default for s in specs}

    @property
    def bytewise(self) -> bool:
        return self._bytewise

    def __len__(self) -> int:
        return len(self._order)

    def __contains__(self, name: str) -> bool:
        return name in self._types

    def get(self, name: str) -> float:
        with self._lock:
            return self._values[name]

    def entry(self, name: str) -> ParamEntry | None:
        with self._lock:
            if name not in self._types:
                return None
            return ParamEntry(name, self._types[name], self._values[name], self._order.index(name))

    def entry_at(self, index: int) -> ParamEntry | None:
        with self._lock:
            if not 0 <= index < len(self._order):
                return None
            name = self._order[index]
            return ParamEntry(name, self._types[name], self._values[name], index)

    def entries(self) -> list[ParamEntry]:
        with self._lock:
            return [ParamEntry(n, self._types[n], self._values[n], i) for i, n in enumerate(self._order)]

    def set(self, name: str, value: float) -> ParamEntry | None:
        """Store a value (rounded and clamped to an integer type's range); None for an unknown name or NaN."""
        with self._lock:
            if name not in self._types or not math.isfinite(value):
                return None
            ptype = self._types[name]
            if ptype in _INT_RANGES:
                lo, hi = _INT_RANGES[ptype]
                value = float(max(lo, min(hi, round(value))))
            self._values[name] = float(value)
            return ParamEntry(name, ptype, self._values[name], self._order.index(name))

    def set_from_wire(self, name: str, wire_value: float) -> ParamEntry | None:
        """PARAM_SET: decode with this autopilot's encoding, then store."""
        with self._lock:
            ptype = self._types.get(name)
        if ptype is None:
            return None
        return self.set(name, decode_value(wire_value, ptype, self._bytewise))

    def wire_value(self, entry: ParamEntry) -> float:
        return encode_value(entry.value, entry.param_type, self._bytewise)
