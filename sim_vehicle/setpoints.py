"""Validation of SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT into setpoints in a vehicle's frame.

Anything malformed (non-finite or absurd values, frames and type masks the emulator does not
model) becomes a :class:`SetpointError` and never reaches the dynamics.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

MAV = mavlink2

# type_mask bits are "ignore" flags (POSITION_TARGET_TYPEMASK).
_POS_BITS = 0b111
_VEL_BITS = 0b111 << 3
_ACC_BITS = 0b111 << 6
_YAW_BIT = 1 << 10
_YAW_RATE_BIT = 1 << 11

#: Largest accepted distance of a position target from the vehicle's origin (m), speed (m/s)
#: and yaw rate (rad/s). Anything beyond is a corrupted or hostile packet, not a command.
MAX_RANGE_M = 100_000.0
MAX_SPEED_M_S = 100.0
MAX_YAW_RATE_RAD_S = 20.0

_LOCAL_FRAMES = (
    MAV.MAV_FRAME_LOCAL_NED,
    MAV.MAV_FRAME_LOCAL_OFFSET_NED,
    MAV.MAV_FRAME_BODY_NED,
    MAV.MAV_FRAME_BODY_OFFSET_NED,
)
_BODY_FRAMES = (MAV.MAV_FRAME_BODY_NED, MAV.MAV_FRAME_BODY_OFFSET_NED)
_GLOBAL_AMSL_FRAMES = (MAV.MAV_FRAME_GLOBAL, MAV.MAV_FRAME_GLOBAL_INT)
_GLOBAL_RELATIVE_FRAMES = (MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


class SetpointError(enum.Enum):
    NON_FINITE = "non_finite"
    UNSUPPORTED_FRAME = "unsupported_frame"
    UNSUPPORTED_MASK = "unsupported_mask"
    OUT_OF_RANGE = "out_of_range"


@dataclass(frozen=True)
class Setpoint:
    """A target in the vehicle's local NED frame (about its own origin)."""

    pos_ned: tuple[float, float, float] | None
    vel_ned: tuple[float, float, float] | None
    yaw_rad: float | None
    yaw_rate_rad_s: float | None


@dataclass(frozen=True)
class _Mask:
    pos: bool
    vel: bool
    yaw: bool
    yaw_rate: bool


def _decode_mask(type_mask: int) -> _Mask | SetpointError:
    groups = []
    for bits in (_POS_BITS, _VEL_BITS, _ACC_BITS):
        ignored = type_mask & bits
        if ignored not in (0, bits):
            return SetpointError.UNSUPPORTED_MASK  # per-axis masks are not modelled
        groups.append(ignored == 0)
    pos, vel, acc = groups
    if not (pos or vel):
        # Acceleration-only or yaw-only targets are not modelled.
        return SetpointError.UNSUPPORTED_MASK
    del acc  # acceleration feed-forward next to a position/velocity target is ignored
    return _Mask(pos, vel, not type_mask & _YAW_BIT, not type_mask & _YAW_RATE_BIT)


def _rotate_yaw(x: float, y: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y


def _finish(
    mask: _Mask,
    pos: tuple[float, float, float] | None,
    vel: tuple[float, float, float],
    yaw: float,
    yaw_rate: float,
) -> Setpoint | SetpointError:
    used = list(vel) if mask.vel else []
    if mask.yaw:
        used.append(yaw)
    if mask.yaw_rate:
        used.append(yaw_rate)
    if pos is not None:
        used += pos
    if not all(math.isfinite(v) for v in used):
        return SetpointError.NON_FINITE
    if pos is not None and max(abs(c) for c in pos) > MAX_RANGE_M:
        return SetpointError.OUT_OF_RANGE
    if mask.vel and math.sqrt(sum(v * v for v in vel)) > MAX_SPEED_M_S:
        return SetpointError.OUT_OF_RANGE
    if mask.yaw_rate and abs(yaw_rate) > MAX_YAW_RATE_RAD_S:
        return SetpointError.OUT_OF_RANGE
    if mask.yaw and abs(yaw) > 4 * math.pi:
        return SetpointError.OUT_OF_RANGE
    return Setpoint(
        pos_ned=pos,
        vel_ned=vel if mask.vel else None,
        yaw_rad=math.remainder(yaw, 2 * math.pi) if mask.yaw else None,
        yaw_rate_rad_s=yaw_rate if mask.yaw_rate else None,
    )


def decode_local(
    msg: MAV.MAVLink_set_position_target_local_ned_message,
    *,
    pos_ned_now: tuple[float, float, float],
    yaw_now: float,
) -> Setpoint | SetpointError:
    """SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED or BODY_OFFSET_NED."""
    frame = msg.coordinate_frame
    if frame not in _LOCAL_FRAMES:
        return SetpointError.UNSUPPORTED_FRAME
    mask = _decode_mask(msg.type_mask)
    if isinstance(mask, SetpointError):
        return mask
    vx, vy, vz = msg.vx, msg.vy, msg.vz
    x, y, z = msg.x, msg.y, msg.z
    if frame in _BODY_FRAMES:
        vx, vy = _rotate_yaw(vx, vy, yaw_now)
        x, y = _rotate_yaw(x, y, yaw_now)
    pos = None
    if mask.pos:
        if frame == MAV.MAV_FRAME_LOCAL_NED:
            pos = (x, y, z)
        else:
            pos = (pos_ned_now[0] + x, pos_ned_now[1] + y, pos_ned_now[2] + z)
    return _finish(mask, pos, (vx, vy, vz), msg.yaw, msg.yaw_rate)


def decode_global(
    msg: MAV.MAVLink_set_position_target_global_int_message,
    *,
    origin: tuple[float, float, float],
    home_alt_m: float,
) -> Setpoint | SetpointError:
    """SET_POSITION_TARGET_GLOBAL_INT with AMSL or home-relative altitude."""
    frame = msg.coordinate_frame
    if frame in _GLOBAL_AMSL_FRAMES:
        alt_offset = 0.0
    elif frame in _GLOBAL_RELATIVE_FRAMES:
        alt_offset = home_alt_m
    else:
        return SetpointError.UNSUPPORTED_FRAME
    mask = _decode_mask(msg.type_mask)
    if isinstance(mask, SetpointError):
        return mask
    pos = None
    if mask.pos:
        lat, lon, alt = msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt + alt_offset
        if not math.isfinite(alt):
            return SetpointError.NON_FINITE
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            return SetpointError.OUT_OF_RANGE
        n, e, d = pymap3d.geodetic2ned(lat, lon, alt, *origin)
        pos = (float(n), float(e), float(d))
    return _finish(mask, pos, (msg.vx, msg.vy, msg.vz), msg.yaw, msg.yaw_rate)
