"""Benchmark: the supervisor's step while N vehicles share one pad, half airborne over it.

    python -m bench.launch_check [--counts 50 100 250] [--ticks 60]

The worst case of launch from shared ground: every vehicle is READY and checks the pad each tick,
and the half that is airborne over it (armed, in the air) blocks it for all (stage_timeout_s is
lifted so none is refused). The vehicles are
ArduCopter states written by the fleet from real MAVLink messages (HEARTBEAT, SYS_STATUS,
EKF_STATUS_REPORT, GPS_RAW_INT, GPS_GLOBAL_ORIGIN, HOME_POSITION, LOCAL_POSITION_NED,
GLOBAL_POSITION_INT, EXTENDED_SYS_STATE, PARAM_VALUE), sans-I/O, time passed in. Reports
Supervisor.step's median and p99 per tick against the 100 ms of a 10 Hz loop.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.config.scenario import load_scenario
from groundstation.live.supervisor import Supervisor
from groundstation.vehicles.fleet import Fleet
from groundstation.vehicles.frames import MissionFrame
from groundstation.vehicles.lifecycle import Phase
from protocols.mavlink.commands import CommandSender

MAV = mavlink2
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"
GUIDED = 4
# ArduCopter SITL's SYS_STATUS present, enabled, health and EKF_STATUS_REPORT flags, ready.
PRESENT, ENABLED, HEALTH, EKF = 0x5371FC2F, 0x52619C2F, 0x57719C2F, 0x33F


def telemetry(sysid: int, origin_e7: tuple[int, int, int], airborne: bool, boot_ms: int) -> list:
    """One round of a placed vehicle's messages, standing on (or 3 m over) the origin."""
    lat, lon, alt = origin_e7
    height_m = 3.0 if airborne else 0.0
    base = MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (MAV.MAV_MODE_FLAG_SAFETY_ARMED * airborne)
    landed = MAV.MAV_LANDED_STATE_IN_AIR if airborne else MAV.MAV_LANDED_STATE_ON_GROUND
    msgs = [
        MAV.MAVLink_heartbeat_message(2, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, base, GUIDED, 4, 3),
        MAV.MAVLink_sys_status_message(
            PRESENT, ENABLED, HEALTH, 200, 12100, -1, 90, 0, 0, 0, 0, 0, 0
        ),
        MAV.MAVLink_ekf_status_report_message(EKF, 0.1, 0.1, 0.1, 0.1, 0.1),
        MAV.MAVLink_gps_raw_int_message(
            boot_ms * 1000, 3, lat, lon, alt, 80, 80, 0, 0, 10, 0, 300, 400, 0, 0
        ),
        MAV.MAVLink_gps_global_origin_message(lat, lon, alt, 0),
        MAV.MAVLink_home_position_message(
            lat, lon, alt, 0.0, 0.0, 0.0, [1, 0, 0, 0], 0.0, 0.0, 0.0
        ),
        MAV.MAVLink_local_position_ned_message(boot_ms, 0.0, 0.0, -height_m, 0.0, 0.0, 0.0),
        MAV.MAVLink_global_position_int_message(
            boot_ms, lat, lon, alt + round(height_m * 1000), round(height_m * 1000), 0, 0, 0, 0
        ),
        MAV.MAVLink_extended_sys_state_message(0, landed),
        MAV.MAVLink_param_value_message(b"GUID_TIMEOUT", 0.5, MAV.MAV_PARAM_TYPE_REAL32, 1, 0),
    ]
    mav, parser = MAV.MAVLink(None, sysid, 1), MAV.MAVLink(None)
    return [parser.parse_char(m.pack(mav)) for m in msgs]


def measure(n: int, ticks: int) -> tuple[float, float, int]:
    """(median ms, p99 ms, vehicles still waiting) of Supervisor.step with ``n`` vehicles."""
    sc = load_scenario(SCENARIO)
    mission = dataclasses.replace(sc.mission, vehicles=("tcp:127.0.0.1:1",) * n,
                                  takeoff_alt_m=(3.0,) * n, stage_timeout_s=1e9)  # fmt: skip
    frame = MissionFrame(*mission.origin, mission.scale)
    origin_e7 = (round(frame.lat_deg * 1e7), round(frame.lon_deg * 1e7), round(frame.alt_m * 1e3))
    fleet = Fleet(frame)
    sup = Supervisor(mission, np.zeros((n, 3)), 0.0, sc.safety)
    sender = CommandSender(own_sysid=255)
    times = []
    for k in range(ticks):
        now = 0.1 * (k + 1)
        for sysid in range(1, n + 1):
            for msg in telemetry(sysid, origin_e7, sysid % 2 == 1, 100 * (k + 1)):
                fleet.ingest(msg, now)
            if k == 0:
                sup.discovered(fleet.vehicles[sysid], sysid - 1, now)
        t0 = time.perf_counter()
        sup.step(now, fleet, sender, lambda _s: False)
        times.append(time.perf_counter() - t0)
        sender.poll(now)
    waiting = sum(life.phase is Phase.READY for life in sup.lifecycles.values())
    steady = np.array(times[ticks // 3 :]) * 1e3
    return float(np.median(steady)), float(np.percentile(steady, 99)), waiting


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[50, 100, 250])
    parser.add_argument("--ticks", type=int, default=60)
    args = parser.parse_args()
    print("| N | waiting to launch | Supervisor.step median | p99 |")
    print("| --- | --- | --- | --- |")
    for n in args.counts:
        median, p99, waiting = measure(n, args.ticks)
        print(f"| {n} | {waiting} | {median:.2f} ms | {p99:.2f} ms |")


if __name__ == "__main__":
    main()
