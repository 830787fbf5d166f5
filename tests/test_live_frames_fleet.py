"""Frames (pymap3d) and fleet state: conversions, validation of telemetry, snapshots."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.vehicles.fleet import ACCURACY_STALE_S, Fleet
from groundstation.vehicles.frames import MissionFrame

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


def local(boot_ms: int, x: float, y: float, z: float, vel=(0.0, 0.0, 0.0), sysid: int = 1):
    return packed(MAV.MAVLink_local_position_ned_message(boot_ms, x, y, z, *vel), sysid)


def origin(lat: float, lon: float, alt_m: float = 584.0, sysid: int = 1):
    msg = MAV.MAVLink_gps_global_origin_message(int(lat * 1e7), int(lon * 1e7), int(alt_m * 1e3))
    return packed(msg, sysid)


def home(lat: float, lon: float, alt_m: float, xyz, sysid: int = 1):
    msg = MAV.MAVLink_home_position_message(
        int(lat * 1e7), int(lon * 1e7), int(alt_m * 1e3), *xyz, [1, 0, 0, 0], 0, 0, 0
    )
    return packed(msg, sysid)


def test_invalid_positions_are_dropped_and_counted() -> None:
    fleet = Fleet(FRAME)
    fleet.ingest(heartbeat(), 0.0)
    good = position(60_000, FRAME.lat_deg + 1e-4, FRAME.lon_deg, 5.0)
    assert fleet.ingest(good, 1.0).global_at == 1.0
    for bad in (
        position(2000, 95.0, 0.0, 5.0),  # latitude out of range
        position(2000, 0.0, 0.0, 5.0),  # ArduPilot's "no position"
        position(2000, FRAME.lat_deg, FRAME.lon_deg, 20_000.0),  # 20 km above home
        position(59_900, FRAME.lat_deg, FRAME.lon_deg, 5.0),  # older than the one we have
    ):
        fleet.ingest(bad, 2.0)
    v = fleet.vehicles[1]
    assert v.rejected == 4
    assert v.global_at == 1.0
    assert v.global_boot_ms == 60_000
    # The boot clock restarted: accepted once a second sample agrees with the first.
    fleet.ingest(position(5, FRAME.lat_deg, FRAME.lon_deg, 0.0), 30.0)
    assert v.global_at == 1.0
    fleet.ingest(position(105, FRAME.lat_deg, FRAME.lon_deg, 0.0), 30.1)
    assert v.global_at == 30.1
    assert fleet.ingest(local(1000, 1.0, 2.0, -3.0), 31.0).position_at == 31.0
    for bad in (
        local(1100, math.nan, 2.0, -3.0),
        local(1100, 2e5, 2.0, -3.0),  # 200 km from its origin
        local(1100, 1.0, 2.0, -3.0, vel=(500.0, 0.0, 0.0)),  # 500 m/s
        local(900, 1.0, 2.0, -3.0),  # older
    ):
        fleet.ingest(bad, 32.0)
    assert v.rejected == 9  # the four, the first sample after the reboot, and these four
    assert v.local_ned == (1.0, 2.0, -3.0)
    assert v.position_at == 31.0


def placed_fleet(sysids=(1, 2, 3)) -> Fleet:
    """Vehicles with their EKF origins at known mission-frame points (ENU m)."""
    fleet = Fleet(FRAME)
    for sysid in sysids:
        fleet.ingest(heartbeat(sysid), 0.0)
    return fleet


def test_snapshot_places_each_local_solution_through_its_own_origin_and_home() -> None:
    fleet = placed_fleet()
    # Vehicle 1's EKF origin 12 m east, 4 m south of the mission origin, at 590 m AMSL; its home
    # 0.5 m below that origin (x, y, z in its local frame). Vehicle 2's origin elsewhere.
    lat, lon = FRAME.geodetic_from_enu(np.array([[12.0, -4.0, 0.0], [-3.0, 7.0, 0.0]]))
    fleet.ingest(origin(lat[0], lon[0], 590.0, sysid=1), 0.5)
    fleet.ingest(home(lat[0], lon[0], 589.5, (0.0, 0.0, 0.5), sysid=1), 0.5)
    fleet.ingest(origin(lat[1], lon[1], sysid=2), 0.5)
    fleet.ingest(home(lat[1], lon[1], 584.0, (1.0, -1.0, 0.0), sysid=2), 0.5)
    fleet.ingest(local(10, 2.0, 3.0, -5.5, sysid=1), 1.0)  # 2 m north, 3 m east, 6 m above home
    fleet.ingest(local(10, -1.0, 1.0, -2.0, sysid=2), 1.5)
    fleet.ingest(local(10, 0.0, 0.0, 0.0, sysid=3), 1.5)  # no origin: cannot be placed
    snap = fleet.snapshot(2.0)
    assert snap.sysids.tolist() == [1, 2, 3]
    expected = [[(12.0 + 3.0) / 10, (-4.0 + 2.0) / 10, 6.0 / 10],
                [(-3.0 + 1.0) / 10, (7.0 - 1.0) / 10, 2.0 / 10]]  # fmt: skip
    # The origin's 1e-7 degree steps are about 1 cm: 1e-3 domain units at 10 m/unit.
    np.testing.assert_allclose(snap.pos_domain[:2], expected, atol=1.5e-3)
    assert np.all(np.isnan(snap.pos_domain[2]))
    np.testing.assert_allclose(snap.position_age_s, [1.0, 0.5, 0.5])
    assert snap.index() == {1: 0, 2: 1, 3: 2}
    assert fleet.vehicles[1].height_m == pytest.approx(6.0)
    assert not fleet.vehicles[3].has_position


def test_snapshot_carries_measured_velocity_uncertainty_and_airborne() -> None:
    """LOCAL_POSITION_NED's vx, vy, vz (NED m/s) in domain units/s; the reported 1-sigma error;
    airborne = armed and not landed (EXTENDED_SYS_STATE), as last reported."""
    fleet = placed_fleet()
    fleet.ingest(local(10, 0.0, 0.0, -6.0, vel=(1.0, -2.0, 0.5), sysid=1), 1.0)
    estimator = MAV.MAVLink_estimator_status_message(0, 0x3FF, 0, 0, 0, 0, 0, 0, 0.3, 0.4)
    fleet.ingest(packed(estimator, 1), 1.0)
    gps = MAV.MAVLink_gps_raw_int_message(0, 3, 0, 0, 0, 80, 80, 0, 0, 10, 0, 600, 800, 0, 0)
    fleet.ingest(packed(gps, 2), 1.0)
    landed = MAV.MAVLink_extended_sys_state_message(0, MAV.MAV_LANDED_STATE_ON_GROUND)
    fleet.ingest(packed(landed, 2), 1.0)
    disarmed = MAV.MAVLink_heartbeat_message(2, 3, 81, 4, 3, 3)
    fleet.ingest(packed(disarmed, 3), 1.0)
    snap = fleet.snapshot(2.0)
    # north 1 m/s, east −2 m/s, down 0.5 m/s: x (east) −0.2, y (north) 0.1, z (up) −0.05 units/s
    np.testing.assert_allclose(snap.vel_domain[0], [-0.2, 0.1, -0.05])
    # The estimator's own accuracy (PX4), else the GPS's (ArduPilot), else unknown.
    np.testing.assert_allclose(snap.sigma_m, [0.5, 1.0, np.nan])
    assert snap.airborne.tolist() == [True, False, False]


def test_an_accuracy_that_stops_coming_is_unknown_not_kept() -> None:
    """PX4's GPS_RAW_INT is a stream the service stops: its last accuracy must not stand in
    when the estimator's own is invalid."""
    fleet = placed_fleet()
    gps = MAV.MAVLink_gps_raw_int_message(0, 3, 0, 0, 0, 80, 80, 0, 0, 10, 0, 300, 400, 0, 0)
    fleet.ingest(packed(gps, 1), 1.0)
    invalid = MAV.MAVLink_estimator_status_message(0, 0x3FF, 0, 0, 0, 0, 0, 0, math.nan, 0.4)
    fleet.ingest(packed(invalid, 1), 1.0)
    v = fleet.vehicles[1]
    assert v.sigma_at(1.0 + ACCURACY_STALE_S) == pytest.approx(0.5)
    assert math.isnan(v.sigma_at(1.1 + ACCURACY_STALE_S))
    valid = MAV.MAVLink_estimator_status_message(0, 0x3FF, 0, 0, 0, 0, 0, 0, 0.6, 0.8)
    fleet.ingest(packed(valid, 1), 9.0)
    assert v.sigma_at(9.0) == pytest.approx(1.0)


def test_a_step_the_velocity_cannot_explain_is_a_glitch_dropped_counted_and_reported() -> None:
    fleet = placed_fleet((1,))
    v = fleet.vehicles[1]
    # Flying north at 2 m/s, sampled at 10 Hz: consistent, accepted.
    for k in range(10):
        fleet.ingest(local(1000 + 100 * k, 0.2 * k, 0.0, -5.0, vel=(2.0, 0.0, 0.0)), 0.1 * k)
    assert v.local_ned == pytest.approx((1.8, 0.0, -5.0))
    # The altitude jumps by 1.3 m for one sample (PX4 SIH's global altitude did), then back.
    fleet.ingest(local(2000, 2.0, 0.0, -6.3, vel=(2.0, 0.0, 0.0)), 1.0)
    assert v.local_ned == pytest.approx((1.8, 0.0, -5.0))  # never stored
    assert v.position_at == pytest.approx(0.9)
    fleet.ingest(local(2100, 2.2, 0.0, -5.0, vel=(2.0, 0.0, 0.0)), 1.1)
    assert v.local_ned == pytest.approx((2.2, 0.0, -5.0))
    assert v.local_track.glitches == 1
    assert fleet.glitches == 1
    assert v.rejected == 1
    (event,) = fleet.drain_events()
    assert event.text.startswith("vehicle 1: LOCAL_POSITION_NED jumped 1.30 m")
    assert fleet.drain_events() == []


def test_a_level_that_stays_is_accepted_once_the_kinematic_bound_covers_it() -> None:
    """A reset that stays (3 m east at once, hovering) is rejected until the bound 0.5 m +
    a·T²/4 (a = 5 m/s²) reaches 3 m, at T = √2 s; the vehicle's position is stale by then."""
    fleet = placed_fleet((1,))
    v = fleet.vehicles[1]
    fleet.ingest(local(1000, 0.0, 0.0, -5.0), 0.0)
    accepted = []
    for k in range(1, 30):
        fleet.ingest(local(1000 + 100 * k, 0.0, 3.0, -5.0), 0.1 * k)
        accepted.append(v.local_ned == (0.0, 3.0, -5.0))
    first = accepted.index(True) + 1
    assert first == 15  # T = 1.5 s: the first sample past √2 s
    assert v.local_track.glitches == 14
    assert all(accepted[first - 1 :])
    (event,) = fleet.drain_events()
    assert "LOCAL_POSITION_NED jumped 3.00 m" in event.text


def test_small_home_steps_in_the_air_do_not_add_up() -> None:
    fleet = placed_fleet((1,))
    fleet.ingest(home(FRAME.lat_deg, FRAME.lon_deg, 584.0, (0.0, 0.0, 0.0)), 0.0)
    fleet.ingest(
        packed(MAV.MAVLink_extended_sys_state_message(0, MAV.MAV_LANDED_STATE_IN_AIR)), 1.0
    )
    for k in range(1, 11):  # 0.4 m a step, each under the tolerance: 4 m in all
        fleet.ingest(home(FRAME.lat_deg, FRAME.lon_deg, 584.0 + 0.4 * k, (0.0, 0.0, -0.4 * k)),
                     1.0 + k)  # fmt: skip
    v = fleet.vehicles[1]
    assert v.home_e7[2] == 584_000
    assert v.home_local_ned == (0.0, 0.0, 0.0)


def test_origin_and_home_are_frozen_in_the_air() -> None:
    fleet = placed_fleet((1,))
    fleet.ingest(origin(FRAME.lat_deg, FRAME.lon_deg), 0.0)
    fleet.ingest(home(FRAME.lat_deg, FRAME.lon_deg, 584.0, (0.0, 0.0, 0.0)), 0.0)
    air = MAV.MAVLink_extended_sys_state_message(0, MAV.MAV_LANDED_STATE_IN_AIR)
    fleet.ingest(packed(air), 1.0)
    moved_lat = FRAME.lat_deg + 1e-4  # 11 m north
    fleet.ingest(origin(moved_lat, FRAME.lon_deg), 2.0)
    fleet.ingest(home(moved_lat, FRAME.lon_deg, 584.0, (0.0, 0.0, 0.0)), 2.0)
    v = fleet.vehicles[1]
    assert v.origin_e7[0] == int(FRAME.lat_deg * 1e7)
    assert v.home_e7[0] == int(FRAME.lat_deg * 1e7)
    fleet.ingest(home(moved_lat, FRAME.lon_deg, 585.2, (0.0, 0.0, -1.2)), 2.5)  # PX4 does
    assert v.rejected == 3
    assert [e.text for e in fleet.drain_events()] == [
        "vehicle 1: GPS_GLOBAL_ORIGIN moved 11.1 m in the air: the one from before takeoff is "
        "kept for this flight",
        "vehicle 1: HOME_POSITION moved 11.1 m in the air: the one from before takeoff is kept "
        "for this flight",
    ]  # once a flight each
    ground = MAV.MAVLink_extended_sys_state_message(0, MAV.MAV_LANDED_STATE_ON_GROUND)
    fleet.ingest(packed(ground), 3.0)
    fleet.ingest(origin(moved_lat, FRAME.lon_deg), 4.0)  # on the ground it may change
    assert v.origin_e7[0] == int(moved_lat * 1e7)
    assert v.origin_en_m[1] == pytest.approx(11.1, abs=0.1)
