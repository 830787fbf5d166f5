"""Frames (pymap3d) and fleet state: conversions, validation of telemetry, snapshots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.fleet import Fleet
from groundstation.frames import MissionFrame

MAV = mavlink2
FRAME = MissionFrame(-35.363262, 149.165237, 584.0, scale_m=10.0)


A_M, E2 = 6378137.0, 6.69437999014e-3  # WGS-84


def radii(lat_deg: float) -> tuple[float, float]:
    """Meridian (M) and prime-vertical (N) radii of curvature of WGS-84 at ``lat_deg``."""
    s2 = math.sin(math.radians(lat_deg)) ** 2
    return A_M * (1 - E2) / (1 - E2 * s2) ** 1.5, A_M / math.sqrt(1 - E2 * s2)


def test_north_and_east_offsets_match_independent_geodesy() -> None:
    d = 1e-3  # degrees
    enu = FRAME.enu_from_geodetic(
        np.array([FRAME.lat_deg + d, FRAME.lat_deg]), np.array([FRAME.lon_deg, FRAME.lon_deg + d]),
        np.array([7.0, 0.0]),
    )  # fmt: skip
    # Small offsets on the origin's level (h = 584 m): arcs of radius M + h and (N + h)·cos φ.
    m, n = radii(FRAME.lat_deg)
    h, rad = FRAME.alt_m, math.radians(d)
    assert enu[0, 1] == pytest.approx((m + h) * rad, abs=0.005)
    assert abs(enu[0, 0]) < 1e-6
    east = (n + h) * math.cos(math.radians(FRAME.lat_deg)) * rad
    assert enu[1, 0] == pytest.approx(east, abs=0.005)
    assert enu[0, 2] == 7.0


def test_round_trips_and_domain_units() -> None:
    rng = np.random.default_rng(3)
    pos = rng.uniform(-20, 20, (50, 3))
    lat, lon = FRAME.geodetic_from_enu(pos)
    back = FRAME.enu_from_geodetic(lat, lon, pos[:, 2])
    np.testing.assert_allclose(back[:, :2], pos[:, :2], atol=1e-6)
    np.testing.assert_allclose(FRAME.domain_from_enu(pos), pos / 10.0)
    np.testing.assert_allclose(FRAME.enu_from_domain(FRAME.domain_from_enu(pos)), pos)


def test_velocity_leaves_as_ned_metres_per_second() -> None:
    u = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.1, -0.2, -0.05]])
    ned = FRAME.vel_ned_from_domain(u)
    np.testing.assert_allclose(ned[:3], [[0, 10, 0], [10, 0, 0], [0, 0, -10]])
    np.testing.assert_allclose(FRAME.domain_from_vel_ned(ned), u)


def packed(msg, sysid: int = 1, compid: int = 1):
    data = msg.pack(MAV.MAVLink(None, sysid, compid))
    return MAV.MAVLink(None).parse_char(data)


def heartbeat(sysid: int = 1, mav_type: int = 2, compid: int = 1):
    return packed(MAV.MAVLink_heartbeat_message(mav_type, 3, 217, 4, 4, 3), sysid, compid)


def position(boot_ms: int, lat: float, lon: float, rel_m: float, sysid: int = 1):
    msg = MAV.MAVLink_global_position_int_message(
        boot_ms, int(lat * 1e7), int(lon * 1e7), 584000 + int(rel_m * 1000), int(rel_m * 1000),
        0, 0, 0, 0,
    )  # fmt: skip
    return packed(msg, sysid)


def test_a_vehicle_exists_once_it_sent_a_vehicle_heartbeat() -> None:
    fleet = Fleet(FRAME)
    assert fleet.ingest(position(1, -35.36, 149.16, 3.0), 0.0) is None
    assert fleet.ingest(heartbeat(mav_type=MAV.MAV_TYPE_GCS), 0.0) is None
    assert fleet.ingest(heartbeat(compid=154), 0.0) is None  # a camera, not the autopilot
    v = fleet.ingest(heartbeat(), 0.1)
    assert v is not None
    assert v.armed
    assert v.custom_mode == 4
    assert v.autopilot == MAV.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert fleet.ignored == 3


def test_invalid_positions_are_dropped_and_counted() -> None:
    fleet = Fleet(FRAME)
    fleet.ingest(heartbeat(), 0.0)
    good = position(60_000, FRAME.lat_deg + 1e-4, FRAME.lon_deg, 5.0)
    assert fleet.ingest(good, 1.0).position_at == 1.0
    for bad in (
        position(2000, 95.0, 0.0, 5.0),  # latitude out of range
        position(2000, 0.0, 0.0, 5.0),  # ArduPilot's "no position"
        position(2000, FRAME.lat_deg, FRAME.lon_deg, 20_000.0),  # 20 km above home
        position(59_900, FRAME.lat_deg, FRAME.lon_deg, 5.0),  # older than the one we have
    ):
        fleet.ingest(bad, 2.0)
    v = fleet.vehicles[1]
    assert v.rejected == 4
    assert v.position_at == 1.0
    assert v.position_boot_ms == 60_000
    rebooted = position(5, FRAME.lat_deg, FRAME.lon_deg, 0.0)  # boot clock restarted: accepted
    fleet.ingest(rebooted, 30.0)
    assert v.position_at == 30.0


def test_snapshot_in_domain_units_with_ages() -> None:
    fleet = Fleet(FRAME)
    for sysid in (1, 2, 3):
        fleet.ingest(heartbeat(sysid), 0.0)
    lat, lon = FRAME.geodetic_from_enu(np.array([[12.0, -4.0, 0.0], [-3.0, 7.0, 0.0]]))
    fleet.ingest(position(10, lat[0], lon[0], 6.0, sysid=1), 1.0)
    fleet.ingest(position(10, lat[1], lon[1], 2.0, sysid=2), 1.5)
    snap = fleet.snapshot(2.0)
    assert snap.sysids.tolist() == [1, 2, 3]
    # 1e-7 degree steps of GLOBAL_POSITION_INT are about 1 cm: 1e-3 domain units at 10 m/unit.
    expected = [[1.2, -0.4, 0.6], [-0.3, 0.7, 0.2]]
    np.testing.assert_allclose(snap.pos_domain[:2], expected, atol=1.5e-3)
    assert np.all(np.isnan(snap.pos_domain[2]))
    np.testing.assert_allclose(snap.position_age_s, [1.0, 0.5, np.inf])
    assert snap.index() == {1: 0, 2: 1, 3: 2}


def test_snapshot_carries_measured_velocity_and_airborne() -> None:
    """GLOBAL_POSITION_INT's vx, vy, vz (NED cm/s) in domain units/s; airborne = armed and not
    landed (EXTENDED_SYS_STATE), as last reported."""
    fleet = Fleet(FRAME)
    for sysid in (1, 2, 3):
        fleet.ingest(heartbeat(sysid), 0.0)  # armed (base_mode 217)
    msg = MAV.MAVLink_global_position_int_message(
        10, int(FRAME.lat_deg * 1e7), int(FRAME.lon_deg * 1e7), 590000, 6000, 100, -200, 50, 0
    )
    fleet.ingest(packed(msg, 1), 1.0)
    landed = MAV.MAVLink_extended_sys_state_message(0, MAV.MAV_LANDED_STATE_ON_GROUND)
    fleet.ingest(packed(landed, 2), 1.0)
    disarmed = MAV.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3)
    fleet.ingest(packed(disarmed, 3), 1.0)
    snap = fleet.snapshot(2.0)
    # north 1 m/s, east −2 m/s, down 0.5 m/s: x (east) −0.2, y (north) 0.1, z (up) −0.05 units/s
    np.testing.assert_allclose(snap.vel_domain[0], [-0.2, 0.1, -0.05])
    assert snap.airborne.tolist() == [True, False, False]
