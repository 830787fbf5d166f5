"""COMMAND_LONG / COMMAND_INT: every command is answered with a COMMAND_ACK.

Unknown commands get MAV_RESULT_UNSUPPORTED; parameters that a command needs but that are not
finite (or not valid) get MAV_RESULT_DENIED, and are counted. A message interval is valid up to
what MESSAGE_INTERVAL can report (int32 microseconds, about 36 minutes).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import MAVLinkMessage
from sim_vehicle import telemetry

if TYPE_CHECKING:
    from sim_vehicle.vehicle import Vehicle

MAV = mavlink2
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces arming/disarming.
FORCE_MAGIC = 21196.0
#: Longest message interval (us): MESSAGE_INTERVAL.interval_us is an int32.
MAX_INTERVAL_US = 2**31 - 1


@dataclass(frozen=True)
class Command:
    """A COMMAND_LONG or COMMAND_INT, with its seven parameters as floats."""

    command: int
    params: tuple[float, float, float, float, float, float, float]


def on_command_long(v: Vehicle, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
    cmd = Command(
        msg.command,
        (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7),
    )
    return _dispatch(v, cmd, msg, now)


def on_command_int(v: Vehicle, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
    # x and y are integers (degrees * 1e7 for global frames); none of the handled commands uses
    # them as coordinates, so they are passed on as numbers.
    cmd = Command(
        msg.command,
        (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z),
    )
    return _dispatch(v, cmd, msg, now)


def ack(command: int, result: int, request: MAVLinkMessage) -> MAVLinkMessage:
    return MAV.MAVLink_command_ack_message(
        command=command,
        result=result,
        progress=0,
        result_param2=0,
        target_system=request.get_srcSystem(),
        target_component=request.get_srcComponent(),
    )


def _dispatch(v: Vehicle, cmd: Command, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
    v.counters.commands += 1
    handler = _COMMANDS.get(cmd.command)
    if handler is None:
        v.counters.commands_unsupported += 1
        return [ack(cmd.command, MAV.MAV_RESULT_UNSUPPORTED, msg)]
    result, extra = handler(v, cmd, now)
    if result == MAV.MAV_RESULT_DENIED:
        v.counters.commands_invalid += 1
    return [ack(cmd.command, result, msg), *extra]


Outcome = tuple[int, list[MAVLinkMessage]]


def _int_param(value: float, lo: int, hi: int) -> int | None:
    if not math.isfinite(value) or value != int(value) or not lo <= value <= hi:
        return None
    return int(value)


def _arm_disarm(v: Vehicle, cmd: Command, now: float) -> Outcome:
    arm = _int_param(cmd.params[0], 0, 1)
    if arm is None:
        return MAV.MAV_RESULT_DENIED, []
    force = cmd.params[1] == FORCE_MAGIC
    return (v.arm(now, force=force) if arm else v.disarm(now, force=force)), []


def _takeoff(v: Vehicle, cmd: Command, now: float) -> Outcome:
    return v.takeoff(now, cmd.params[6]), []


def _land(v: Vehicle, _cmd: Command, now: float) -> Outcome:
    return v.request_mode(v.flavour.mode(v.flavour.land_mode), now), []


def _rtl(v: Vehicle, _cmd: Command, now: float) -> Outcome:
    return v.request_mode(v.flavour.mode(v.flavour.rtl_mode), now), []


def _set_mode(v: Vehicle, cmd: Command, now: float) -> Outcome:
    spec = v.flavour.decode_mode_command(*cmd.params[:3])
    if spec is None:
        return MAV.MAV_RESULT_DENIED, []
    return v.request_mode(spec, now), []


def _set_message_interval(v: Vehicle, cmd: Command, now: float) -> Outcome:
    msg_id = _int_param(cmd.params[0], 0, 0xFFFFFF)
    interval_us = cmd.params[1]
    if msg_id is None or msg_id not in telemetry.STREAMABLE or not math.isfinite(interval_us):
        return MAV.MAV_RESULT_DENIED, []
    if interval_us == -1:
        v.streams.set_interval(msg_id, 0.0, now)
    elif interval_us == 0:
        v.streams.set_interval(msg_id, None, now)
    elif 0 < interval_us <= MAX_INTERVAL_US:
        v.streams.set_interval(msg_id, interval_us * 1e-6, now)
    else:
        return MAV.MAV_RESULT_DENIED, []
    return MAV.MAV_RESULT_ACCEPTED, []


def _get_message_interval(v: Vehicle, cmd: Command, _now: float) -> Outcome:
    msg_id = _int_param(cmd.params[0], 0, 0xFFFF)
    if msg_id is None or msg_id not in telemetry.STREAMABLE:
        return MAV.MAV_RESULT_DENIED, []
    interval = v.streams.interval(msg_id)
    interval_us = -1 if interval is None else round(interval * 1e6)
    return MAV.MAV_RESULT_ACCEPTED, [MAV.MAVLink_message_interval_message(msg_id, interval_us)]


def _send_once(v: Vehicle, msg_id: int, now: float) -> Outcome:
    msg = telemetry.build(v, msg_id, now, v.snapshot())
    if msg is None:
        return MAV.MAV_RESULT_FAILED, []  # e.g. HOME_POSITION before home is set
    return MAV.MAV_RESULT_ACCEPTED, [msg]


def _request_message(v: Vehicle, cmd: Command, now: float) -> Outcome:
    msg_id = _int_param(cmd.params[0], 0, 0xFFFFFF)
    if msg_id is None:
        return MAV.MAV_RESULT_DENIED, []
    if msg_id not in telemetry.REQUESTABLE:
        return MAV.MAV_RESULT_UNSUPPORTED, []
    return _send_once(v, msg_id, now)


def _request_autopilot_capabilities(v: Vehicle, cmd: Command, now: float) -> Outcome:
    if cmd.params[0] != 1.0:
        return MAV.MAV_RESULT_ACCEPTED, []
    return _send_once(v, MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now)


def _get_home_position(v: Vehicle, _cmd: Command, now: float) -> Outcome:
    return _send_once(v, MAV.MAVLINK_MSG_ID_HOME_POSITION, now)


_COMMANDS: dict[int, Callable[[Vehicle, Command, float], Outcome]] = {
    MAV.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    MAV.MAV_CMD_NAV_TAKEOFF: _takeoff,
    MAV.MAV_CMD_NAV_LAND: _land,
    MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    MAV.MAV_CMD_DO_SET_MODE: _set_mode,
    MAV.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    MAV.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
    MAV.MAV_CMD_REQUEST_MESSAGE: _request_message,
    MAV.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _request_autopilot_capabilities,
    MAV.MAV_CMD_GET_HOME_POSITION: _get_home_position,
}
