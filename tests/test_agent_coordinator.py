"""One agent's mission, sans-I/O: the team's phases agreed from what the agent hears.

The vehicle is a `fleet.VehicleState` as telemetry would leave it (healthy, or already flying in
GUIDED); the team is a `NeighbourView`. Time is passed in; nothing sleeps.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from vehicle_states import place, set_height

from groundstation.agent.controller import AgentStep
from groundstation.agent.coordinator import LINGER_S, AgentCoordinator
from groundstation.agent.neighbours import NeighbourView
from groundstation.config.live import load_live
from groundstation.safety import FilterStatus
from groundstation.vehicles.control import Mode
from groundstation.vehicles.fleet import VehicleState
from groundstation.vehicles.lifecycle import SETPOINT_TIMEOUT_S
from groundstation.vehicles.lifecycle import Phase as LifePhase
from protocols.bus.payload import Flag, Phase
from protocols.mavlink.commands import CommandSender

MAV = mavlink2
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"
GUIDED, LAND = 4, 9
PREARM = MAV.MAV_SYS_STATUS_PREARM_CHECK


def vehicle(*, flying: bool, rel_alt_m: float = 3.0) -> VehicleState:
    v = VehicleState(1, autopilot=MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode=GUIDED)
    v.sensors_present = v.sensors_enabled = v.sensors_health = PREARM
    v.estimator_flags = MAV.EKF_POS_HORIZ_ABS
    v.last_rx = v.heartbeat_at = 0.0
    place(v)
    v.params["GUID_TIMEOUT"] = SETPOINT_TIMEOUT_S
    if flying:
        v.base_mode = MAV.MAV_MODE_FLAG_SAFETY_ARMED
        set_height(v, rel_alt_m)
        v.landed_state = MAV.MAV_LANDED_STATE_IN_AIR
    else:
        v.landed_state = MAV.MAV_LANDED_STATE_ON_GROUND
    return v


def team(phases, *, flags=None, age=0.0) -> NeighbourView:
    n = len(phases)
    return NeighbourView(
        sysids=np.arange(2, 2 + n),
        pos_enu_m=np.zeros((n, 3)),
        vel_enu_mps=np.zeros((n, 3)),
        age_s=np.full(n, age),
        phase=np.array([int(p) for p in phases], dtype=int),
        flags=np.array([int(f) for f in (flags or [Flag.NONE] * n)], dtype=int),
    )


def step_result(speed: float = 0.0, ghosts: tuple[int, ...] = ()) -> AgentStep:
    return AgentStep(np.array([speed, 0.0, 0.0]), np.zeros(3), 0.3, (), ghosts, ghosts, np.inf,
                     FilterStatus.INACTIVE, False)  # fmt: skip


@pytest.fixture
def mission():
    return load_live(SCENARIO)[1]


def airborne(mission, *, autostart=True):
    """A coordinator whose (flying, adopted) vehicle is under control: team phase AIRBORNE."""
    import dataclasses

    coord = AgentCoordinator(dataclasses.replace(mission, autostart=autostart), 0,
                             np.array([-0.35, -0.8, 0.3]), 0.0, z_floor=0.2)  # fmt: skip
    v = vehicle(flying=True)
    sender = CommandSender(own_sysid=255)
    assert coord.attach(v, 0.0)
    assert coord.adopted
    now = 0.0
    while coord.lifecycle.phase is not LifePhase.AIRBORNE:
        now += 0.1
        coord.step(now, v, team([]), sender)
        assert now < 5.0, coord.describe()
    return coord, v, sender, now


def test_a_vehicle_on_the_ground_waits_for_the_start_command(mission):
    import dataclasses

    coord = AgentCoordinator(dataclasses.replace(mission, autostart=False), 0,
                             np.zeros(3), 0.0, z_floor=0.2)  # fmt: skip
    v = vehicle(flying=False)
    sender = CommandSender(own_sysid=255)
    assert coord.attach(v, 0.0)
    for k in range(20):
        coord.step(0.1 * k, v, team([Phase.IDLE] * 4), sender)
    assert coord.lifecycle.phase is LifePhase.READY
    assert coord.phase is Phase.IDLE
    assert coord.command("start", 2.0, sender) == "ok: starting"
    coord.step(2.1, v, team([Phase.IDLE] * 4), sender)
    assert coord.lifecycle.phase is LifePhase.LAUNCHING
    assert coord.phase is Phase.PREPARING
    assert sender.outstanding > 0  # the first launch step's command is out


def test_a_late_agent_starts_when_the_team_is_on_its_way(mission):
    import dataclasses

    coord = AgentCoordinator(dataclasses.replace(mission, autostart=False), 0,
                             np.zeros(3), 0.0, z_floor=0.2)  # fmt: skip
    v = vehicle(flying=False)
    sender = CommandSender(own_sysid=255)
    coord.attach(v, 0.0)
    coord.step(0.1, v, team([Phase.TAKING_OFF, Phase.IDLE]), sender)
    assert coord.started
    assert any("on its way" in e.text for e in coord.events)
    # A stale teammate (age beyond stale_after_s) is no evidence.
    late = AgentCoordinator(dataclasses.replace(mission, autostart=False), 0, np.zeros(3), 0.0,
                            z_floor=0.2)  # fmt: skip
    late.attach(v, 0.0)
    late.step(0.1, v, team([Phase.COVERING], age=mission.stale_after_s + 1), sender)
    assert not late.started


def test_airborne_waits_for_the_team_then_stages_then_covers_together(mission):
    coord, v, sender, now = airborne(mission)
    assert coord.phase is Phase.AIRBORNE
    coord.step(now + 0.1, v, team([Phase.AIRBORNE, Phase.TAKING_OFF, Phase.AIRBORNE,
                                    Phase.STAGING]), sender)  # fmt: skip
    assert coord.phase is Phase.STAGING  # someone is already staging: go
    assert coord.control().mode is Mode.STAGE
    np.testing.assert_allclose(coord.control().target, [-0.35, -0.8, 0.3])
    coord.observe(now + 0.2, step_result(), np.array([-0.35, -0.79, 0.3]), team([]), sender)
    assert coord.phase is Phase.STAGED
    # Not everyone is staged: hold at the start.
    coord.step(now + 0.3, v, team([Phase.STAGED, Phase.STAGING, Phase.STAGED, Phase.STAGED]),
               sender)  # fmt: skip
    assert coord.phase is Phase.STAGED
    coord.step(now + 0.4, v, team([Phase.STAGED] * 4), sender)
    assert coord.phase is Phase.COVERING
    assert coord.control().mode is Mode.COVER


def test_the_airborne_barrier_counts_the_expected_team(mission):
    coord, v, sender, now = airborne(mission)
    # Three of four teammates airborne: wait (count = 5 in the scenario).
    coord.step(now + 0.1, v, team([Phase.AIRBORNE] * 3), sender)
    assert coord.phase is Phase.AIRBORNE
    coord.step(now + 0.2, v, team([Phase.AIRBORNE] * 3 + [Phase.FAILED]), sender)
    assert coord.phase is Phase.STAGING  # a failed one does not hold the others back
    # A local barrier (cells do not cover the domain): the teammates heard are enough.
    coord2, v2, sender2, now2 = airborne(mission)
    coord2.step(now2 + 0.1, v2, team([Phase.AIRBORNE]), sender2, everyone_in_view=False)
    assert coord2.phase is Phase.STAGING


def test_the_airborne_barrier_has_a_deadline(mission):
    coord, v, sender, now = airborne(mission)
    coord.step(now + 0.1, v, team([]), sender)
    assert coord.phase is Phase.AIRBORNE
    coord.step(now + mission.healthy_timeout_s + 1.0, v, team([]), sender)
    assert coord.phase is Phase.STAGING
    assert any("without them" in e.text for e in coord.events)


def test_a_restarted_agent_joins_a_covering_team_directly(mission):
    coord, v, sender, now = airborne(mission, autostart=False)
    assert coord.started  # adopted while flying
    coord.step(now + 0.1, v, team([Phase.COVERING] * 4), sender)
    assert coord.phase is Phase.COVERING
    assert any("joining" in e.text for e in coord.events)


def covering(mission):
    coord, v, sender, now = airborne(mission)
    coord.step(now + 0.1, v, team([Phase.COVERING] * 4), sender)
    assert coord.phase is Phase.COVERING
    return coord, v, sender, now + 0.1


def test_settled_then_converged_when_every_covering_teammate_is_settled(mission):
    coord, _, sender, now = covering(mission)
    others = team([Phase.COVERING] * 4)
    t = now
    while t < now + mission.converge_hold_s + 0.3:
        t += 0.1
        coord.observe(t, step_result(0.001), np.zeros(3), others, sender)
    assert coord.settled
    assert Flag.SETTLED in coord.flags
    assert coord.ending is None  # the teammates are not settled yet
    settled = team([Phase.COVERING] * 4, flags=[Flag.SETTLED] * 4)
    coord.observe(t + 0.1, step_result(0.001), np.zeros(3), settled, sender)
    assert coord.converged_at == pytest.approx(t + 0.1)
    assert coord.ending == "land"
    assert Flag.ENDING in coord.flags
    assert coord.phase is Phase.LANDING  # the managed descent under the filter
    assert coord.control().descend


def test_no_convergence_while_a_ghost_is_held_off_or_the_team_changes(mission):
    coord, _, sender, now = covering(mission)
    others = team([Phase.COVERING] * 4, flags=[Flag.SETTLED] * 4)
    t = now
    for _ in range(100):
        t += 0.1
        coord.observe(t, step_result(0.0, ghosts=(9,)), np.zeros(3), others, sender)
    assert not coord.settled
    unsettled = team([Phase.COVERING] * 4)  # so that settling does not end the mission here
    for _ in range(round(mission.converge_hold_s / 0.1) + 3):
        t += 0.1
        coord.observe(t, step_result(0.0), np.zeros(3), unsettled, sender)
    assert coord.settled
    fewer = team([Phase.COVERING] * 3)
    coord.observe(t + 0.1, step_result(0.0), np.zeros(3), fewer, sender)
    assert not coord.settled  # a teammate left: settle again
    assert coord.ending is None


def test_ending_spreads_through_the_team_and_keeps_rtl(mission):
    coord, v, sender, now = covering(mission)
    rtl = team([Phase.COVERING, Phase.LANDING], flags=[Flag.NONE, Flag.ENDING | Flag.RTL])
    coord.step(now + 0.1, v, rtl, sender)
    assert coord.ending == "rtl"
    assert coord.flags == Flag.ENDING | Flag.RTL
    assert coord.lifecycle.phase is LifePhase.RETURNING
    assert coord.phase is Phase.LANDING


def test_pause_resume_and_landing_this_vehicle_alone(mission):
    coord, _, sender, now = covering(mission)
    assert coord.command("pause", now, sender) == "ok: paused, hovering"
    assert coord.phase is Phase.HOLDING
    assert coord.control().mode is Mode.HOLD
    assert coord.command("resume", now, sender) == "ok: resumed"
    assert coord.control().mode is Mode.COVER
    assert coord.command("status", now, sender).startswith("ok: covering")
    assert coord.command("land", now, sender, only_this=True) == "ok: landing"
    assert coord.phase is Phase.LANDING
    assert coord.ending is None  # the others carry on
    assert Flag.ENDING not in coord.flags
    # At the descent's floor, LAND is commanded.
    coord.observe(now + 1.0, step_result(), np.array([0.0, 0.0, coord.z_land]), team([]), sender)
    assert coord.lifecycle.phase is LifePhase.RETURNING
    cmd = [m for _, m in sender.poll(now + 1.0) if m.get_type() == "COMMAND_LONG"]
    assert any(m.command == MAV.MAV_CMD_DO_SET_MODE and m.param2 == LAND for m in cmd)


def test_an_adopted_vehicle_lands_even_if_the_mission_ended_before_it_was_under_control(
    mission,
):
    import dataclasses

    coord = AgentCoordinator(dataclasses.replace(mission, autostart=False), 0, np.zeros(3), 0.0,
                             z_floor=0.2)  # fmt: skip
    v = vehicle(flying=True, rel_alt_m=8.0)
    sender = CommandSender(own_sysid=255)
    coord.attach(v, 0.0)
    ending = team([Phase.LANDING], flags=[Flag.ENDING])
    coord.step(0.1, v, ending, sender)
    assert coord.lifecycle.phase is not LifePhase.LANDED  # never "stays on the ground"
    t = 0.1
    while coord.descending_since is None:
        t += 0.1
        coord.step(t, v, ending, sender)
        assert t < 5.0, coord.describe()
    assert coord.phase is Phase.LANDING


def test_the_agent_finishes_after_its_vehicle_is_down(mission):
    coord, v, sender, now = covering(mission)
    coord.command("land", now, sender)
    coord.observe(now + 0.1, step_result(), np.array([0.0, 0.0, 0.0]), team([]), sender)
    v.base_mode = 0  # disarmed on the ground
    v.landed_state = MAV.MAV_LANDED_STATE_ON_GROUND
    coord.step(now + 0.2, v, team([]), sender)
    assert coord.phase is Phase.LANDED
    assert not coord.finished(now + 0.2 + LINGER_S - 0.1)
    assert coord.finished(now + 0.2 + LINGER_S)


def test_an_agent_restarted_over_a_flying_vehicle_asks_for_what_places_it(mission):
    """The vehicle sent its origin and home when they were set, long before this agent: it asks
    for them (MAV_CMD_REQUEST_MESSAGE) and adopts the vehicle once they are there."""
    coord = AgentCoordinator(mission, 0, np.zeros(3), 0.0, z_floor=0.2)
    v = vehicle(flying=True)
    v.origin_en_m = v.home_local_ned = None  # heard nothing of them yet
    for msg_id in (MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, MAV.MAVLINK_MSG_ID_HOME_POSITION):
        del v.msg_seen[msg_id]
    sender = CommandSender(own_sysid=255)
    assert not coord.attach(v, 0.0, sender)
    asked = []
    for k in range(3):
        for _, msg in sender.poll(0.1 * k):
            asked.append((msg.command, int(msg.param1)))
            ack = MAV.MAVLink_command_ack_message(msg.command, 0, 0, 0, 255, 190)
            sender.on_ack(ack, (1, 1), 0.1 * k)
    request = MAV.MAV_CMD_REQUEST_MESSAGE
    assert (request, MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN) in asked
    assert (request, MAV.MAVLINK_MSG_ID_HOME_POSITION) in asked
    place(v, height_m=3.0)
    assert coord.attach(v, 0.5, sender)
    assert coord.adopted
