"""A small, real parameter set with the MAVLink parameter protocol's value encodings."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

_INT_FORMATS = {
    mavlink2.MAV_PARAM_TYPE_UINT8: "<B",
    mavlink2.MAV_PARAM_TYPE_INT8: "<b",
    mavlink2.MAV_PARAM_TYPE_UINT16: "<H",
    mavlink2.MAV_PARAM_TYPE_INT16: "<h",
    mavlink2.MAV_PARAM_TYPE_UINT32: "<I",
    mavlink2.MAV_PARAM_TYPE_INT32: "<i",
}
REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
INT8 = mavlink2.MAV_PARAM_TYPE_INT8
INT16 = mavlink2.MAV_PARAM_TYPE_INT16
INT32 = mavlink2.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: MAVLink name (at most 16 characters), default, type and valid range."""

    name: str
    default: float
    type: int = REAL32
    lo: float = -math.inf
    hi: float = math.inf

    def __post_init__(self) -> None:
        if len(self.name) > 16:
            raise ValueError(f"parameter name {self.name!r} is longer than 16 characters")
        if not self.lo <= self.default <= self.hi:
            raise ValueError(f"default of {self.name} is outside its range")

    @property
    def is_integer(self) -> bool:
        return self.type in _INT_FORMATS

    def coerce(self, value: float) -> float | None:
        """The value to store, or None if it is not finite or out of range."""
        if not math.isfinite(value):
            return None
        if self.is_integer:
            value = float(round(value))
        return value if self.lo <= value <= self.hi else None


def encode_wire(spec: ParamSpec, value: float, *, bytewise: bool) -> float:
    """``param_value`` as sent: a float, or (bytewise, PX4) the integer's bytes read as a float."""
    if not (bytewise and spec.is_integer):
        return float(value)
    raw = struct.pack(_INT_FORMATS[spec.type], int(value)).ljust(4, b"\0")
    return struct.unpack("<f", raw)[0]


def decode_wire(spec: ParamSpec, wire: float, *, bytewise: bool) -> float:
    """Inverse of :func:`encode_wire` for a received ``PARAM_SET``."""
    if not (bytewise and spec.is_integer):
        return float(wire)
    fmt = _INT_FORMATS[spec.type]
    raw = struct.pack("<f", wire)[: struct.calcsize(fmt)]
    return float(struct.unpack(fmt, raw)[0])


class ParamStore:
    """Parameter values of one vehicle, in a fixed index order."""

    def __init__(self, specs: Iterable[ParamSpec], overrides: Mapping[str, float] = {}) -> None:
        self.specs = tuple(specs)
        self._by_name = {spec.name: spec for spec in self.specs}
        self._index = {spec.name: k for k, spec in enumerate(self.specs)}
        self._values = {spec.name: float(spec.default) for spec in self.specs}
        #: Bumped on every change, so derived settings know when to refresh.
        self.version = 0
        for name, value in overrides.items():
            if not self.set(name, value):
                raise ValueError(f"invalid value {value!r} for parameter {name}")

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    def __len__(self) -> int:
        return len(self.specs)

    def spec(self, name: str) -> ParamSpec | None:
        return self._by_name.get(name)

    def index(self, name: str) -> int:
        return self._index[name]

    def set(self, name: str, value: float) -> bool:
        """Store ``value`` if valid for ``name``; False (and no change) otherwise."""
        spec = self._by_name.get(name)
        if spec is None:
            return False
        stored = spec.coerce(value)
        if stored is None:
            return False
        if stored != self._values[name]:
            self._values[name] = stored
            self.version += 1
        return True
