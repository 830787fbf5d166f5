"""Small MAVLink microservices of a vehicle: parameters, an empty mission, streams, time sync."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import MAVLinkMessage
from sim_vehicle.params import decode_wire, encode_wire

if TYPE_CHECKING:
    from sim_vehicle.vehicle import Vehicle

MAV = mavlink2


def param_value(v: Vehicle, name: str) -> MAVLinkMessage:
    spec = v.params.spec(name)
    assert spec is not None
    return MAV.MAVLink_param_value_message(
        param_id=name.encode(),
        param_value=encode_wire(spec, v.params[name], bytewise=v.flavour.param_bytewise),
        param_type=spec.type,
        param_count=len(v.params),
        param_index=v.params.index(name),
    )


def _param_request_list(v: Vehicle, _msg: MAVLinkMessage, _now: float) -> list[MAVLinkMessage]:
    return [param_value(v, spec.name) for spec in v.params.specs]


def _param_request_read(v: Vehicle, msg: MAVLinkMessage, _now: float) -> list[MAVLinkMessage]:
    if msg.param_index >= 0:
        if msg.param_index >= len(v.params):
            v.counters.params_rejected += 1
            return []
        return [param_value(v, v.params.specs[msg.param_index].name)]
    if msg.param_id not in v.params:
        v.counters.params_rejected += 1
        return []
    return [param_value(v, msg.param_id)]


def _param_set(v: Vehicle, msg: MAVLinkMessage, _now: float) -> list[MAVLinkMessage]:
    spec = v.params.spec(msg.param_id)
    if spec is None:
        v.counters.params_rejected += 1
        return []
    value = decode_wire(spec, msg.param_value, bytewise=v.flavour.param_bytewise)
    if not v.params.set(spec.name, value):
        v.counters.params_rejected += 1
    v.refresh_tuning()
    # Echo the value now in force, so a rejected write is visible to the sender.
    return [param_value(v, spec.name)]


def _mission_request_list(_v: Vehicle, msg: MAVLinkMessage, _now: float) -> list[MAVLinkMessage]:
    return [
        MAV.MAVLink_mission_count_message(
            target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent(),
            count=0,
            mission_type=msg.mission_type,
        )
    ]


def _mission_ack(msg: MAVLinkMessage, result: int) -> MAVLinkMessage:
    return MAV.MAVLink_mission_ack_message(
        target_system=msg.get_srcSystem(),
        target_component=msg.get_srcComponent(),
        type=result,
        mission_type=msg.mission_type,
    )


def _mission_count(_v: Vehicle, msg: MAVLinkMessage, _now: float) -> list[MAVLinkMessage]:
    # Uploads are not stored: an empty one is accepted, anything else does not fit.
    result = MAV.MAV_MISSION_ACCEPTED if msg.count == 0 else MAV.MAV_MISSION_NO_SPACE
    return [_mission_ack(msg, result)]


def _mission_clear_all(_v: Vehicle, msg: MAVLinkMessage, _now: float) -> list[MAVLinkMessage]:
    return [_mission_ack(msg, MAV.MAV_MISSION_ACCEPTED)]


def _mission_request(_v: Vehicle, msg: MAVLinkMessage, _now: float) -> list[MAVLinkMessage]:
    return [_mission_ack(msg, MAV.MAV_MISSION_INVALID_SEQUENCE)]


def _request_data_stream(v: Vehicle, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
    groups = v.flavour.data_stream_groups
    if not groups:
        v.counters.ignored += 1
        return []
    if msg.req_stream_id == MAV.MAV_DATA_STREAM_ALL:
        ids = [m for members in groups.values() for m in members]
    else:
        ids = list(groups.get(msg.req_stream_id, ()))
    rate = msg.req_message_rate
    interval = 1.0 / rate if msg.start_stop and rate > 0 else 0.0
    for msg_id in ids:
        v.streams.set_interval(msg_id, interval, now)
    return []


def _timesync(_v: Vehicle, msg: MAVLinkMessage, now: float) -> list[MAVLinkMessage]:
    if msg.tc1 != 0:
        return []  # a reply to someone else's request
    return [MAV.MAVLink_timesync_message(tc1=int(now * 1e9), ts1=msg.ts1)]


def _ping(_v: Vehicle, msg: MAVLinkMessage, _now: float) -> list[MAVLinkMessage]:
    if msg.target_system != 0:
        return []  # a reply, not a request
    return [
        MAV.MAVLink_ping_message(
            time_usec=msg.time_usec,
            seq=msg.seq,
            target_system=msg.get_srcSystem(),
            target_component=msg.get_srcComponent(),
        )
    ]


HANDLERS: dict[int, Callable[[Vehicle, MAVLinkMessage, float], list[MAVLinkMessage]]] = {
    MAV.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _param_request_list,
    MAV.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _param_request_read,
    MAV.MAVLINK_MSG_ID_PARAM_SET: _param_set,
    MAV.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: _mission_request_list,
    MAV.MAVLINK_MSG_ID_MISSION_COUNT: _mission_count,
    MAV.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: _mission_clear_all,
    MAV.MAVLINK_MSG_ID_MISSION_REQUEST_INT: _mission_request,
    MAV.MAVLINK_MSG_ID_MISSION_REQUEST: _mission_request,
    MAV.MAVLINK_MSG_ID_REQUEST_DATA_STREAM: _request_data_stream,
    MAV.MAVLINK_MSG_ID_TIMESYNC: _timesync,
    MAV.MAVLINK_MSG_ID_PING: _ping,
}
