"""Binary payloads of the distributed bus: fixed layout, little-endian, validated on decode.

`VehicleState` (58 bytes):

    offset  size  field
    0       2     magic b"SW"
    2       1     version (1)
    3       1     phase (see `Phase`)
    4       2     sysid (u16)
    6       4     boot id (u32): random per agent start, so a restarted agent's sequence
                  numbers are not mistaken for stale ones
    10      4     seq (u32), +1 per message from one boot
    14      8     stamp_ns (i64): sender's UNIX time in ns
    22      24    pos_enu_m: x east, y north, z up (3 × f64), in the mission frame
    46      12    vel_enu_mps (3 × f32)

Anything else (wrong size, magic, version, a non-finite number, a phase out of range) raises
`PayloadError`, which receivers count and drop.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

MAGIC = b"SW"
VERSION = 1
_STATE = struct.Struct("<2sBBHIIq3d3f")


class PayloadError(ValueError):
    """A bus payload that must be dropped."""


class Phase(IntEnum):
    """Where a vehicle is in its mission; only COVERING vehicles take part in the coverage."""

    IDLE = 0
    PREPARING = 1
    TAKING_OFF = 2
    COVERING = 3
    HOLDING = 4
    LANDING = 5
    LANDED = 6
    FAILED = 7


@dataclass(frozen=True, slots=True)
class VehicleState:
    sysid: int
    boot_id: int
    seq: int
    stamp_ns: int
    phase: Phase
    pos_enu_m: tuple[float, float, float]
    vel_enu_mps: tuple[float, float, float]

    def encode(self) -> bytes:
        return _STATE.pack(
            MAGIC,
            VERSION,
            int(self.phase),
            self.sysid,
            self.boot_id,
            self.seq,
            self.stamp_ns,
            *self.pos_enu_m,
            *self.vel_enu_mps,
        )

    @classmethod
    def decode(cls, data: bytes) -> VehicleState:
        if len(data) != _STATE.size:
            raise PayloadError(f"state payload of {len(data)} bytes, expected {_STATE.size}")
        magic, version, phase, sysid, boot, seq, stamp, *numbers = _STATE.unpack(data)
        if magic != MAGIC or version != VERSION:
            raise PayloadError(f"not a version-{VERSION} state payload")
        if phase not in Phase._value2member_map_:
            raise PayloadError(f"unknown phase {phase}")
        if not all(math.isfinite(v) for v in numbers):
            raise PayloadError("non-finite position or velocity")
        if sysid == 0:
            raise PayloadError("system id 0 is not a vehicle")
        return cls(sysid, boot, seq, stamp, Phase(phase), tuple(numbers[:3]), tuple(numbers[3:]))


STATE_SIZE = _STATE.size
