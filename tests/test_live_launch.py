"""Launch from shared ground (sans-I/O): vehicles whose pads are closer than their clearance are
never airborne together near them; they go one at a time, each flying off before the next.

Vehicle states are written the way the fleet writes them from telemetry (ArduCopter: GUIDED,
armed, height), and the supervisor runs on them tick by tick with mission time passed in.
"""

from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from test_live_loop import scenario
from vehicle_states import ARDUPILOT_READY, place, set_height, set_position

from groundstation.live.supervisor import Supervisor, SwarmPhase
from groundstation.vehicles.control import Mode
from groundstation.vehicles.fleet import Fleet, VehicleState
from groundstation.vehicles.frames import MissionFrame
from groundstation.vehicles.lifecycle import Phase
from protocols.mavlink.commands import CommandSender

MAV = mavlink2
GUIDED = 4
ARMED = MAV.MAV_MODE_FLAG_SAFETY_ARMED
SIGMA = (0.3, 0.4)  # GPS h_acc, v_acc (m): 0.5 m in 3-D, so a pad is clear at 2.5 + 0.2 + 1.0


class Swarm:
    """Three ArduCopter states on one pad (the mission origin), and the supervisor."""

    def __init__(self, **mission) -> None:
        sc = scenario({"vehicles": ["tcp:127.0.0.1:1"] * 3, **mission})
        self.sc = sc
        self.fleet = Fleet(MissionFrame(*sc.mission.origin, sc.mission.scale))
        self.sup = Supervisor(sc.mission, sc.positions, 0.0, sc.safety)  # fmt: skip
        self.sender = CommandSender(own_sysid=255)
        self.t = 0.0
        for sysid in (1, 2, 3):
            v = place(VehicleState(sysid, autopilot=MAV.MAV_AUTOPILOT_ARDUPILOTMEGA))
            v.sensors_present, v.sensors_enabled, v.sensors_health, v.estimator_flags = (
                ARDUPILOT_READY
            )
            v.gps_accuracy_m = SIGMA
            v.params["GUID_TIMEOUT"] = 0.5
            v.landed_state = MAV.MAV_LANDED_STATE_ON_GROUND
            v.last_rx = 0.0
            self.fleet.vehicles[sysid] = v
            self.sup.discovered(v, sysid - 1, 0.0)

    def tick(self, n: int = 1) -> None:
        for _ in range(n):
            self.t += 0.1
            for v in self.fleet.vehicles.values():
                v.last_rx = v.position_at = self.t
                v.msg_seen[MAV.MAVLINK_MSG_ID_GPS_RAW_INT] = self.t  # its accuracy keeps coming
            self.sup.step(self.t, self.fleet, self.sender, lambda _s: False)
            self.sender.poll(self.t)

    def fly(self, sysid: int, height_m: float = 3.0) -> None:
        """The vehicle did what it was told: GUIDED, armed, at its takeoff height."""
        v = self.fleet.vehicles[sysid]
        v.custom_mode, v.base_mode = GUIDED, ARMED | 1
        v.landed_state = MAV.MAV_LANDED_STATE_IN_AIR
        set_height(v, height_m)

    def move(self, sysid: int, north_m: float, east_m: float = 0.0) -> None:
        set_position(self.fleet.vehicles[sysid], north_m, east_m)

    def phase(self, sysid: int) -> Phase:
        return self.sup.lifecycles[sysid].phase


def test_one_pad_launches_one_at_a_time_each_flying_off_first() -> None:
    s = Swarm()
    s.tick(3)
    assert [s.phase(k) for k in (1, 2, 3)] == [Phase.LAUNCHING, Phase.READY, Phase.READY]
    waits = [e.text for e in s.sup.events if "waits to launch" in e.text]
    assert waits == [
        "vehicle 2 waits to launch: vehicle 1 is 0.0 m from its pad (clear at 3.7 m)",
        "vehicle 3 waits to launch: vehicle 1 is 0.0 m from its pad (clear at 3.7 m)",
    ]
    s.fly(1)
    s.tick(2)
    assert s.phase(1) is Phase.AIRBORNE
    assert s.phase(2) is Phase.READY  # vehicle 1 hovers over the pad: it must fly off first
    assert s.sup.mode() is Mode.STAGE  # towards its start position, off the pad
    s.move(1, north_m=3.6)
    s.tick()
    assert s.phase(2) is Phase.READY  # 3.6 m: not yet clear
    s.move(1, north_m=3.8)
    s.tick()
    assert s.phase(2) is Phase.LAUNCHING
    assert s.phase(3) is Phase.READY  # now vehicle 2 is on the pad
    s.fly(2)
    s.tick(2)
    assert s.phase(3) is Phase.READY
    s.move(2, north_m=-4.0)
    s.tick()
    assert s.phase(3) is Phase.LAUNCHING
    assert s.sup.phase is SwarmPhase.WAITING


def test_rtl_is_refused_for_vehicles_that_took_off_from_one_pad() -> None:
    s = Swarm()
    s.tick(3)
    s.fly(1)
    s.tick(2)
    s.move(1, north_m=4.0)
    s.tick()
    answer = s.sup.command("rtl", s.t, s.sender)
    assert answer == ("error: rtl refused: vehicles 1 and 2 took off 0.0 m apart and RTL would "
                      "bring both to that ground; use land")  # fmt: skip
    assert s.sup.command("land", s.t, s.sender) == "ok: land all"


def test_a_pad_that_can_never_clear_is_refused_with_the_pair_and_the_distance() -> None:
    s = Swarm(stage=False)
    s.tick(3)
    s.fly(1)
    s.tick(2)
    failure = s.sup.lifecycles[2].failure
    assert failure == ("not launched: vehicle 1 is 0.0 m from its pad (clear at 3.7 m), and "
                       "stage = false leaves it there")  # fmt: skip
    # The blocker's own start position on the pad: flying off would never clear it.
    s = Swarm()
    start = s.sc.positions[0] * s.sc.mission.scale
    for sysid in (1, 2, 3):
        s.move(sysid, start[1] - 1.0, start[0])  # 1 m south of robot 0's start
    s.tick(3)
    s.fly(1)
    s.tick(2)
    assert s.sup.lifecycles[2].failure == (
        "not launched: vehicle 1 is 0.0 m from its pad (clear at 3.7 m), and its start "
        "position is 1.0 m from that pad"
    )


def test_pads_apart_launch_together() -> None:
    s = Swarm()
    for k in (1, 2, 3):
        s.move(k, 0.0, 4.0 * k)  # 4 m apart, clear at 3.7
    s.tick(3)
    assert all(s.phase(k) is Phase.LAUNCHING for k in (1, 2, 3))
    assert s.sup.pads[3] == pytest.approx([1.2, 0.0, 0.0], abs=1e-3)  # domain units


def test_a_started_mission_with_no_vehicle_heard_yet_waits() -> None:
    sc = scenario({"vehicles": ["tcp:127.0.0.1:1"] * 3})
    fleet = Fleet(MissionFrame(*sc.mission.origin, sc.mission.scale))
    sup = Supervisor(sc.mission, sc.positions, 0.0, sc.safety)
    sup.started = True
    assert sup.step(0.1, fleet, CommandSender(own_sysid=255), lambda _s: False) == []
    assert sup.phase is SwarmPhase.WAITING


def test_a_vehicle_whose_link_is_lost_while_the_mission_ends_is_reported() -> None:
    s = Swarm()
    s.sup.command("start", s.t, s.sender)
    s.tick(3)
    s.fly(1)
    s.tick(3)
    s.sup.command("land", s.t, s.sender)
    assert s.sup.phase is SwarmPhase.ENDING
    s.sup.events.drain()
    assert s.phase(1) is Phase.AIRBORNE
    s.sup.step(s.t + 0.1, s.fleet, s.sender, lambda sysid: sysid == 1)
    assert s.phase(1) is Phase.FAILED
    texts = [e.text for e in s.sup.events]
    assert "vehicle 1 FAILED: link lost while the mission ends" in texts, texts
