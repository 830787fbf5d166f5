"""Binary payloads of the distributed bus: fixed layout, little-endian, validated on decode.

`VehicleState` (65 bytes):

    offset  size  field
    0       2     magic b"SW"
    2       1     version (4)
    3       1     phase (see `Phase`)
    4       1     flags (see `Flag`)
    5       2     sysid (u16)
    7       4     boot id (u32): random per agent start, so a restarted agent's sequence
                  numbers are not mistaken for stale ones
    11      4     seq (u32), +1 per message from one boot
    15      8     stamp_ns (i64): sender's UNIX time in ns when the position was measured
                  (received from the vehicle), not when it was sent
    23      24    pos_enu_m: x east, y north, z up (3 × f64), in the mission frame
    47      12    vel_enu_mps (3 × f32): the vehicle's measured velocity
    59      4     clearance_m (f32): how far the reported position may be off (the vehicle's
                  position uncertainty as the safety filter counts it, ≥ 0), so that a pair
                  keeps d_safe plus both clearances
    63      2     robot (u16): the mission's robot it flies (its camera), ROBOT_UNKNOWN if none

Anything else (wrong size, magic, version, a non-finite number, a phase or flag out of range)
raises `PayloadError`, which receivers count and drop.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag

MAGIC = b"SW"
VERSION = 4  # 4: the robot id
_STATE = struct.Struct("<2sBBBHIIq3d3ffH")
ROBOT_UNKNOWN = 0xFFFF
#: A clearance above this (m) is not a vehicle's position uncertainty.
MAX_CLEARANCE_M = 1000.0


class PayloadError(ValueError):
    """A bus payload that must be dropped."""


class Phase(IntEnum):
    """Where a vehicle is in its mission, in flight order."""

    IDLE = 0  # on the ground; the mission has not started (or the vehicle is not healthy yet)
    PREPARING = 1  # on the ground, launching: mode, arming
    TAKING_OFF = 2
    AIRBORNE = 3  # at its takeoff altitude, waiting for the rest of the team
    STAGING = 4  # flying to its start position
    STAGED = 5  # at its start position, waiting for the team
    COVERING = 6  # the paper's controller
    HOLDING = 7  # paused by the operator, hovering
    LANDING = 8  # managed descent, LAND or RTL
    LANDED = 9
    FAILED = 10


class Flag(IntFlag):
    NONE = 0
    #: Its filtered speed has stayed below converge_speed for converge_hold_s.
    SETTLED = 1
    #: The swarm's mission is ending (converged, operator land/rtl): whoever sees it ends too.
    ENDING = 2
    #: ... by RTL rather than by landing where it is.
    RTL = 4


_FLAG_MASK = int(Flag.SETTLED | Flag.ENDING | Flag.RTL)


@dataclass(frozen=True, slots=True)
class VehicleState:
    sysid: int
    boot_id: int
    seq: int
    stamp_ns: int
    phase: Phase
    pos_enu_m: tuple[float, float, float]
    vel_enu_mps: tuple[float, float, float]
    flags: Flag = Flag.NONE
    clearance_m: float = 0.0
    robot: int = ROBOT_UNKNOWN

    def encode(self) -> bytes:
        return _STATE.pack(
            MAGIC,
            VERSION,
            int(self.phase),
            int(self.flags),
            self.sysid,
            self.boot_id,
            self.seq,
            self.stamp_ns,
            *self.pos_enu_m,
            *self.vel_enu_mps,
            self.clearance_m,
            self.robot,
        )

    @classmethod
    def decode(cls, data: bytes) -> VehicleState:
        if len(data) != _STATE.size:
            raise PayloadError(f"state payload of {len(data)} bytes, expected {_STATE.size}")
        magic, version, phase, flags, sysid, boot, seq, stamp, *numbers, robot = _STATE.unpack(data)
        if magic != MAGIC or version != VERSION:
            raise PayloadError(f"not a version-{VERSION} state payload")
        if phase not in Phase._value2member_map_:
            raise PayloadError(f"unknown phase {phase}")
        if flags & ~_FLAG_MASK:
            raise PayloadError(f"unknown flags {flags:#x}")
        if not all(math.isfinite(v) for v in numbers):
            raise PayloadError("non-finite position, velocity or clearance")
        if not 0.0 <= numbers[6] <= MAX_CLEARANCE_M:
            raise PayloadError(f"clearance {numbers[6]:g} m out of range")
        if sysid == 0:
            raise PayloadError("system id 0 is not a vehicle")
        return cls(
            sysid,
            boot,
            seq,
            stamp,
            Phase(phase),
            tuple(numbers[:3]),
            tuple(numbers[3:6]),
            Flag(flags),
            numbers[6],
            robot,
        )


STATE_SIZE = _STATE.size


@dataclass(frozen=True)
class StampClock:
    """UNIX ns <-> mission seconds: mission = mission0 + (unix − unix0)·speedup."""

    unix0_ns: int
    mission0: float
    speedup: float = 1.0

    def mission_of(self, unix_ns: int) -> float:
        return self.mission0 + (unix_ns - self.unix0_ns) * 1e-9 * self.speedup

    def unix_of(self, mission_s: float) -> int:
        return self.unix0_ns + round((mission_s - self.mission0) / self.speedup * 1e9)
