"""Telemetry message builders: vehicle state + the step's snapshot -> pymavlink message objects."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocols.mavlink.codec import MAVLinkMessage
from sim_vehicle import onboard
from sim_vehicle.faults import GpsFault
from sim_vehicle.snapshot import Snapshot

if TYPE_CHECKING:
    from sim_vehicle.vehicle import Vehicle

MAV = mavlink2
_UINT16_MAX = 0xFFFF
_INT16_MAX = 0x7FFF


def _time_usec(v: Vehicle, now: float) -> int:
    return v.time_boot_ms(now) * 1000


def heartbeat(v: Vehicle, now: float, _snap: Snapshot) -> MAVLinkMessage:
    return v.flavour.heartbeat(v.mode, v.armed, v.system_status(now))


def sys_status(v: Vehicle, now: float, _snap: Snapshot) -> MAVLinkMessage:
    words = v.flavour.sensor_words
    health = words.health
    if not v.gps_fix(now):
        health &= ~MAV.MAV_SYS_STATUS_SENSOR_GPS
    if not v.position_ok():
        health &= ~MAV.MAV_SYS_STATUS_AHRS
    if not v.prearm_health(now):
        health &= ~MAV.MAV_SYS_STATUS_PREARM_CHECK
    if v.battery_low:
        health &= ~MAV.MAV_SYS_STATUS_SENSOR_BATTERY
    b = v.battery
    return MAV.MAVLink_sys_status_message(
        onboard_control_sensors_present=words.present,
        onboard_control_sensors_enabled=words.enabled,
        onboard_control_sensors_health=health,
        load=200,
        voltage_battery=round(b.voltage_v * 1000),
        current_battery=round(b.current_a * 100),
        battery_remaining=round(b.remaining * 100),
        drop_rate_comm=0,
        errors_comm=0,
        errors_count1=0,
        errors_count2=0,
        errors_count3=0,
        errors_count4=0,
        onboard_control_sensors_present_extended=0,
        onboard_control_sensors_enabled_extended=0,
        onboard_control_sensors_health_extended=0,
    )


def gps_raw_int(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage:
    i = v.body
    h_acc, v_acc = v.gps_accuracy_m(now)
    if not v.gps_fix(now):
        fix, eph, sats = MAV.GPS_FIX_TYPE_NO_FIX, _UINT16_MAX, 0
    elif v.gps is GpsFault.DEGRADED:
        fix, eph, sats = MAV.GPS_FIX_TYPE_3D_FIX, 500, 6
    else:
        fix, eph, sats = MAV.GPS_FIX_TYPE_3D_FIX, 80, 14
    has_fix = fix == MAV.GPS_FIX_TYPE_3D_FIX
    return MAV.MAVLink_gps_raw_int_message(
        time_usec=_time_usec(v, now),
        fix_type=fix,
        lat=snap.lat_e7[i] if has_fix else 0,
        lon=snap.lon_e7[i] if has_fix else 0,
        alt=snap.alt_mm[i] if has_fix else 0,
        eph=eph,
        epv=eph,
        vel=round(snap.groundspeed[i] * 100) if has_fix else _UINT16_MAX,
        cog=snap.hdg_cdeg[i] if has_fix else _UINT16_MAX,
        satellites_visible=sats,
        alt_ellipsoid=0,
        h_acc=round(h_acc * 1000) if has_fix else 0,
        v_acc=round(v_acc * 1000) if has_fix else 0,
        vel_acc=0,
        hdg_acc=0,
        yaw=0,
    )


def global_position_int(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage | None:
    # Not sent without an absolute position estimate: a ground station then sees it go stale.
    if not v.position_ok():
        return None
    i = v.body
    return MAV.MAVLink_global_position_int_message(
        time_boot_ms=v.time_boot_ms(now),
        lat=snap.lat_e7[i],
        lon=snap.lon_e7[i],
        alt=snap.alt_mm[i],
        relative_alt=snap.rel_alt_mm[i],
        vx=snap.vx_cm[i],
        vy=snap.vy_cm[i],
        vz=snap.vz_cm[i],
        hdg=snap.hdg_cdeg[i],
    )


def local_position_ned(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage | None:
    # Relative to the vehicle's own EKF origin, which exists once the EKF has used GPS.
    if not v.home_set:
        return None
    i = v.body
    return MAV.MAVLink_local_position_ned_message(
        time_boot_ms=v.time_boot_ms(now),
        x=snap.x[i],
        y=snap.y[i],
        z=snap.z[i],
        vx=snap.vx[i],
        vy=snap.vy[i],
        vz=snap.vz[i],
    )


def attitude(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage:
    i = v.body
    return MAV.MAVLink_attitude_message(
        time_boot_ms=v.time_boot_ms(now),
        roll=snap.roll[i],
        pitch=snap.pitch[i],
        yaw=snap.yaw[i],
        rollspeed=0.0,
        pitchspeed=0.0,
        yawspeed=snap.yawspeed[i],
    )


def vfr_hud(v: Vehicle, _now: float, snap: Snapshot) -> MAVLinkMessage:
    i = v.body
    return MAV.MAVLink_vfr_hud_message(
        airspeed=snap.groundspeed[i],
        groundspeed=snap.groundspeed[i],
        heading=snap.hdg_cdeg[i] // 100,
        throttle=50 if v.flying else 0,
        alt=snap.alt_m[i],
        climb=-snap.vz[i],
    )


def home_position(v: Vehicle, now: float, snap: Snapshot) -> MAVLinkMessage | None:
    if not v.home_set:
        return None
    lat, lon, alt = v.origin
    up = snap.home_up_m[v.body]  # home is where the EKF origin is, unless it is being corrected
    return MAV.MAVLink_home_position_message(
        latitude=round(lat * 1e7),
        longitude=round(lon * 1e7),
        altitude=round((alt + up) * 1e3),
        x=0.0,
        y=0.0,
        z=-up,
        q=[1.0, 0.0, 0.0, 0.0],
        approach_x=0.0,
        approach_y=0.0,
        approach_z=0.0,
        time_usec=_time_usec(v, now),
    )


def gps_global_origin(v: Vehicle, now: float, _snap: Snapshot) -> MAVLinkMessage | None:
    if not v.home_set:
        return None
    lat, lon, alt = v.origin
    return MAV.MAVLink_gps_global_origin_message(
        latitude=round(lat * 1e7),
        longitude=round(lon * 1e7),
        altitude=round(alt * 1e3),
        time_usec=_time_usec(v, now),
    )


def extended_sys_state(v: Vehicle, _now: float, _snap: Snapshot) -> MAVLinkMessage:
    return MAV.MAVLink_extended_sys_state_message(
        vtol_state=v.flavour.vtol_state, landed_state=v.landed_state()
    )


def battery_status(v: Vehicle, _now: float, _snap: Snapshot) -> MAVLinkMessage:
    b = v.battery
    if not v.battery_low:
        charge = MAV.MAV_BATTERY_CHARGE_STATE_OK
    elif b.remaining > 0.05:
        charge = MAV.MAV_BATTERY_CHARGE_STATE_LOW
    else:
        charge = MAV.MAV_BATTERY_CHARGE_STATE_CRITICAL
    return MAV.MAVLink_battery_status_message(
        id=0,
        battery_function=MAV.MAV_BATTERY_FUNCTION_ALL,
        type=MAV.MAV_BATTERY_TYPE_LIPO,
        temperature=_INT16_MAX,
        voltages=[round(b.voltage_v * 1000)] + [_UINT16_MAX] * 9,
        current_battery=round(b.current_a * 100),
        current_consumed=round(b.consumed_mah),
        energy_consumed=-1,
        battery_remaining=round(b.remaining * 100),
        time_remaining=0,
        charge_state=charge,
        voltages_ext=[0, 0, 0, 0],
        mode=MAV.MAV_BATTERY_MODE_UNKNOWN,
        fault_bitmask=0,
    )


def estimator_report(v: Vehicle, now: float, _snap: Snapshot) -> MAVLinkMessage:
    return v.flavour.estimator_report(v.estimator_state(now), _time_usec(v, now))


def autopilot_version(v: Vehicle, _now: float, _snap: Snapshot) -> MAVLinkMessage:
    f = v.flavour
    return MAV.MAVLink_autopilot_version_message(
        capabilities=f.capabilities,
        flight_sw_version=f.flight_sw_version,
        middleware_sw_version=0,
        os_sw_version=0,
        board_version=0,
        flight_custom_version=[0] * 8,
        middleware_custom_version=[0] * 8,
        os_custom_version=[0] * 8,
        vendor_id=0,
        product_id=0,
        uid=v.uid,
        uid2=list(v.uid.to_bytes(8, "little")) + [0] * 10,
    )


Builder = Callable[["Vehicle", float, Snapshot], MAVLinkMessage | None]

_BUILDERS: dict[int, Builder] = {
    MAV.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    MAV.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    MAV.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    MAV.MAVLINK_MSG_ID_ATTITUDE: attitude,
    MAV.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    MAV.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin,
    MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    MAV.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT: estimator_report,
    MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS: estimator_report,
    **onboard.BUILDERS,
}
#: Messages that can be streamed (SET_MESSAGE_INTERVAL) and requested once (REQUEST_MESSAGE).
STREAMABLE = frozenset(_BUILDERS)
REQUESTABLE = STREAMABLE | {MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION}


def build(v: Vehicle, msg_id: int, now: float, snap: Snapshot) -> MAVLinkMessage | None:
    """The message ``msg_id`` of ``v`` at ``now``, or None if it has nothing to report yet."""
    if msg_id == MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return autopilot_version(v, now, snap)
    # Each autopilot reports its estimator in its own message only.
    estimators = (MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT, MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS)
    if msg_id in estimators and msg_id != v.flavour.estimator_msg_id:
        return None
    builder = _BUILDERS.get(msg_id)
    return None if builder is None else builder(v, now, snap)
