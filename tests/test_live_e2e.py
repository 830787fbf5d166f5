"""End to end: the live service flies scenarios/paper-live.toml against the real emulator.

Every test flies with `flights.fly` (the emulator and the service in one event loop, sped up).
Safety is checked on the emulator's ground truth, not on what the service believes.
"""

from __future__ import annotations

import asyncio
import logging
import socket
from pathlib import Path

import numpy as np
import pytest
from flights import SCENARIO, SPEEDUP, WALL_TIMEOUT_S, Flight, fly, mission_phase
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.config.live import load_live
from groundstation.live.figures import plot_run
from groundstation.live.service import MissionService
from groundstation.live.supervisor import SwarmPhase
from groundstation.offline.simulate import FilteredVelocity, simulate
from groundstation.safety import SafetyFilter
from groundstation.vehicles.frames import MissionFrame
from groundstation.vehicles.lifecycle import Phase
from protocols.link_faults import LinkFaults
from sim_vehicle.server import Swarm

# "flights": one at a time (the loadgroup note in pyproject.toml)
pytestmark = [pytest.mark.slow, pytest.mark.asyncio, pytest.mark.xdist_group("flights")]
log = logging.getLogger(__name__)
MAV = mavlink2


def offline_optimum(robots: list[int] | None = None) -> float:
    """H at the end of `simulate` of the same scenario (with the same safety filter)."""
    scenario, _, safety = load_live(SCENARIO)
    start = scenario.positions if robots is None else scenario.positions[robots]
    dt = 0.05
    flt = SafetyFilter(safety, scenario.problem.domain, period_s=dt)

    def velocity(x: np.ndarray, u: np.ndarray) -> FilteredVelocity:
        return FilteredVelocity(flt.filter(x, u, scenario.problem.radius(x[:, 2])).u_safe)

    result = simulate(scenario.problem, start, duration=60.0, dt=dt, velocity_filter=velocity)
    return float(result.H[-1])


@pytest.fixture(scope="module")
def optimum() -> float:
    return offline_optimum()


def assert_all_landed(flight: Flight, expected: int = 5) -> None:
    sup = flight.service.supervisor
    landed = [s for s, life in sup.lifecycles.items() if life.phase is Phase.LANDED]
    assert len(landed) == expected, sup.status()
    for i in range(flight.swarm.count):
        truth = flight.swarm.truth(i)
        if truth.alive:
            assert not truth.armed, f"vehicle {truth.sysid} still armed"
            assert not truth.flying


def final_coverage(service: MissionService) -> tuple[float, int]:
    """H and active count at the convergence the supervisor reported."""
    for _t, text in service.events:
        if text.startswith("converged"):
            H = float(text.split("H = ")[1].split()[0])
            active = int(text.split("with ")[1].split()[0])
            return H, active
    raise AssertionError("never converged: " + "; ".join(t for _, t in service.events[-8:]))


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
async def test_paper_mission_converges_safely_and_lands(
    tmp_path: Path, flavour: str, optimum: float
) -> None:
    flight = await fly(tmp_path, flavour=flavour)
    sup = flight.service.supervisor
    assert sup.phase is SwarmPhase.DONE, sup.status()
    H, active = final_coverage(flight.service)
    assert active == 5
    assert abs(H - optimum) <= 0.02 * optimum, (H, optimum)
    d_safe_m = flight.service.safety.d_safe * flight.service.config.scale
    assert flight.min_distance_m >= d_safe_m, flight.min_distance_m
    assert_all_landed(flight)
    assert flight.service.loop.nonfinite_total == 0
    run = tmp_path / "run"
    for name in ("telemetry.tlog", "states.csv", "setpoints.csv", "metrics.csv", "events.log"):
        assert (run / name).stat().st_size > 0, name
    log.info("%s: H = %.6f (offline %.6f), closest pair %.3f m", flavour, H, optimum,
             flight.min_distance_m)  # fmt: skip
    if flavour == "ardupilot":
        for png in plot_run(run):
            assert png.stat().st_size > 10_000
        tlog = mavutil.mavlink_connection(str(run / "telemetry.tlog"))
        kinds = set()
        while (msg := tlog.recv_match()) is not None:
            kinds.add(msg.get_type())
        tlog.close()
        assert {"GLOBAL_POSITION_INT", "SET_POSITION_TARGET_LOCAL_NED", "COMMAND_ACK"} <= kinds


def relative_alt_jumps(run: Path) -> int:
    """Steps of more than 1 m between consecutive GLOBAL_POSITION_INT.relative_alt samples of one
    vehicle in the run's tlog (what the service used to take as z)."""
    tlog = mavutil.mavlink_connection(str(run / "telemetry.tlog"))
    last: dict[int, float] = {}
    jumps = 0
    while (msg := tlog.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        rel = msg.relative_alt / 1000.0
        jumps += abs(rel - last.get(msg.get_srcSystem(), rel)) > 1.0
        last[msg.get_srcSystem()] = rel
    tlog.close()
    return jumps


async def test_px4_whose_home_altitude_jumps_in_flight_converges_safely_and_lands(
    tmp_path: Path, optimum: float
) -> None:
    """PX4 SITL with SIH: relative_alt (and HOME_POSITION) jumped 1.1-1.9 m every few tenths of a
    second in flight. Taken as z, that drove the vertical setpoints, staging never finished and a
    pair came to 1.02 m against d_safe 2.5 m. The service flies the local solution."""
    flight = await fly(
        tmp_path, flavour="px4", swarm_changes={"alt_jitter_m": 1.3, "velocity_bias_m_s": 0.25}
    )
    service = flight.service
    assert service.supervisor.phase is SwarmPhase.DONE, service.supervisor.status()
    H, active = final_coverage(service)
    assert active == 5
    assert abs(H - optimum) <= 0.02 * optimum, (H, optimum)
    assert flight.min_distance_m >= service.safety.d_safe * service.config.scale
    assert_all_landed(flight)
    assert relative_alt_jumps(tmp_path / "run") > 50  # the jumps were there
    assert service.fleet.glitches == 0  # and not in the solutions it flies by
    held = [e for _, e in service.events if "HOME_POSITION moved" in e]
    assert len(held) == 5  # once a flight, each
    # PX4's onboard link was asked for less: ~350 messages/s a vehicle unasked.
    now = service.clock.now()
    rates = [service.network.report(s, now).rate_in_hz for s in range(1, 6)]
    log.info(
        "closest pair %.3f m; telemetry in per vehicle after the requests: %s /s",
        flight.min_distance_m,
        rates,
    )
    assert all(rate < 40.0 for rate in rates)


@pytest.mark.parametrize("flavour", ["ardupilot", "px4"])
async def test_five_vehicles_from_one_home_are_never_airborne_within_d_safe(
    tmp_path: Path, flavour: str, optimum: float
) -> None:
    """Homes 0 m apart (SITL started with its defaults): they launch one at a time, each flying
    off the pad before the next climbs; on the emulator's truth no two flying vehicles, from the
    first centimetre of climb, ever come within d_safe."""
    flight = await fly(tmp_path, flavour=flavour, swarm_changes={"spacing_m": 0.0})
    service = flight.service
    assert service.supervisor.phase is SwarmPhase.DONE, service.supervisor.status()
    waits = [e for _, e in service.events if "waits to launch" in e]
    assert len(waits) >= 4
    d_safe_m = service.safety.d_safe * service.config.scale
    assert flight.min_distance_m >= d_safe_m, flight.min_distance_m
    H, active = final_coverage(service)
    assert active == 5
    assert abs(H - optimum) <= 0.02 * optimum, (H, optimum)
    assert_all_landed(flight)
    log.info("%s from one home: closest flying pair %.3f m", flavour, flight.min_distance_m)


async def test_operator_commands_over_the_control_socket(tmp_path: Path) -> None:
    answers: list[str] = []
    held: list[float] = []

    async def operate(_swarm: Swarm, service: MissionService) -> None:
        await coverage_time(service, 2.0)
        reader, writer = await asyncio.open_connection(*service.control_address)

        async def say(text: str) -> None:
            writer.write(text.encode() + b"\n")
            await writer.drain()
            answers.append((await reader.readline()).decode().strip())

        await say("pause")
        paused_at = service.clock.now()
        while service.clock.now() < paused_at + 1.0:
            await asyncio.sleep(service.config.period_s / SPEEDUP)
            held.append(float(np.abs(service.last_tick.u_domain).max()))
        await say("resume")
        await say("land 3")
        await say("status")
        writer.close()

    flight = await fly(tmp_path, during=operate)
    service = flight.service
    assert answers[:3] == ["ok: paused, hovering", "ok: resumed", "ok: landing 3"]
    assert answers[3].startswith("covering")
    # Hovering while paused: zero nominal velocity; only the safety filter may still nudge a pair
    # that sits at the barrier (its margin), by millimetres per second.
    assert max(held[2:]) < 0.005
    _H, active = final_coverage(service)
    assert active == 4  # the others re-cover vehicle 3's area
    assert service.supervisor.phase is SwarmPhase.DONE
    assert flight.min_distance_m >= service.safety.d_safe * service.config.scale
    assert_all_landed(flight)


async def coverage_time(service: MissionService, seconds: float) -> float:
    """Wait until coverage has run ``seconds`` of mission time; returns the mission time."""
    started = await mission_phase(service, SwarmPhase.COVERING, WALL_TIMEOUT_S)
    while service.clock.now() < started + seconds:
        await asyncio.sleep(service.config.period_s / SPEEDUP)
    return service.clock.now()


def event_time(service: MissionService, text: str) -> float:
    times = [t for t, e in service.events if text in e]
    assert times, f"no event {text!r}"
    return times[0]


async def test_killed_vehicle_is_excluded_and_the_rest_recover(tmp_path: Path) -> None:
    killed: list[float] = []

    async def kill_during_coverage(swarm: Swarm, service: MissionService) -> None:
        await coverage_time(service, 3.0)
        swarm.kill(0)  # system id 1, robot 0
        killed.append(service.clock.now())

    flight = await fly(tmp_path, during=kill_during_coverage)
    service = flight.service
    (t_kill,) = killed
    stale = event_time(service, "vehicle 1 telemetry stale") - t_kill
    lost = event_time(service, "vehicle 1 telemetry lost") - t_kill
    log.info("kill detected: stale after %.2f s, excluded after %.2f s", stale, lost)
    assert stale <= 3.0
    # Excluded at the first tick after lost_after_s. At 5x a tick period is 20 ms of wall time,
    # so a tick or two late under a loaded CI (seen: 3.23 s) is scheduling, not detection.
    assert lost <= service.config.lost_after_s + 5 * service.config.period_s
    H, active = final_coverage(service)
    four = offline_optimum([1, 2, 3, 4])
    log.info("four vehicles: H = %.6f, offline optimum %.6f", H, four)
    assert active == 4
    assert H >= 0.9 * four
    assert service.supervisor.phase is SwarmPhase.DONE
    assert flight.min_distance_m >= service.safety.d_safe * service.config.scale
    assert_all_landed(flight, expected=4)


async def test_mission_completes_safely_with_loss_and_latency(tmp_path: Path) -> None:
    seed = 7
    faults = LinkFaults(loss=0.10, latency_s=0.05)
    flight = await fly(tmp_path, seed=seed, swarm_changes={"faults": faults})
    service = flight.service
    assert service.supervisor.phase is SwarmPhase.DONE, service.supervisor.status()
    assert flight.min_distance_m >= service.safety.d_safe * service.config.scale
    drops = sum(flight.swarm.counters(i)["injected_drops"]["downlink"] for i in range(5))
    assert drops > 100  # the loss really happened
    assert service.counters().seq_lost > 100  # and the service saw it as sequence gaps
    reports = [service.network.report(s, service.clock.now()) for s in range(1, 6)]
    losses = [r.loss_pct for r in reports if r is not None]
    log.info("link loss seen per vehicle: %s", losses)
    assert len(losses) == 5
    assert all(5.0 < loss < 15.0 for loss in losses)  # 10 % injected downlink loss
    assert_all_landed(flight)


def _spoof_frames(sysid: int, frame: MissionFrame, xyz_domain: tuple[float, float, float]):
    """HEARTBEAT + GLOBAL_POSITION_INT of a fake vehicle claiming ``sysid``, packed by pymavlink."""
    mav = MAV.MAVLink(None, sysid, 1)
    lat, lon = frame.geodetic_from_enu(frame.enu_from_domain(np.array(xyz_domain)))
    z_mm = int(xyz_domain[2] * frame.scale_m * 1000)
    heartbeat = MAV.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3)
    position = MAV.MAVLink_global_position_int_message(
        0, int(lat[0] * 1e7), int(lon[0] * 1e7), 584000 + z_mm, z_mm, 0, 0, 0, 0
    )
    return [heartbeat.pack(mav), position.pack(mav)]


async def test_duplicate_system_id_from_another_address_is_ignored(tmp_path: Path) -> None:
    fake = (1.5, 0.9, 2.5)  # domain units: a corner, well away from vehicle 3
    merged: list[bool] = []

    async def spoof(_swarm: Swarm, service: MissionService) -> None:
        await coverage_time(service, 2.0)
        target = service.links[0].local_address
        frame = service.frame
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        try:
            until = service.clock.now() + 3.0
            while service.clock.now() < until:
                for data in _spoof_frames(3, frame, fake):
                    sock.sendto(data, target)
                await asyncio.sleep(service.config.period_s / SPEEDUP)
                snap = service.fleet.snapshot(service.clock.now(), [3])
                merged.append(bool(np.linalg.norm(snap.pos_domain[0] - fake) < 0.5))
        finally:
            sock.close()

    flight = await fly(tmp_path, udp=True, during=spoof)
    service = flight.service
    assert merged
    assert not any(merged), "the spoofed position reached vehicle 3's state"
    assert any("duplicate system id 3/1" in e for _, e in service.events)
    assert service.router.duplicates >= 20
    assert "duplicate system id 3/1" in (tmp_path / "run" / "events.log").read_text()
    assert service.supervisor.phase is SwarmPhase.DONE
    assert_all_landed(flight)


async def test_malformed_traffic_changes_only_counters(tmp_path: Path) -> None:
    seed = 11
    log.info("malformed traffic seed %d", seed)
    rng = np.random.default_rng(seed)
    before: dict[str, int] = {}

    async def garbage(_swarm: Swarm, service: MissionService) -> None:
        await coverage_time(service, 2.0)
        target = service.links[0].local_address
        before.update(service.counters().as_dict())
        mav = MAV.MAVLink(None, 3, 1)
        good = MAV.MAVLink_global_position_int_message(0, 1, 2, 3, 4, 0, 0, 0, 0).pack(mav)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        gcs = MAV.MAVLink(None, 200, 1)
        datagrams = [
            rng.integers(0, 256, 300, dtype=np.uint8).tobytes(),  # noise
            good[: len(good) // 2],  # truncated
            bytes(bad_crc),  # damaged
            bytes([0xFD]) * 64,  # fake start markers
            # a well-formed ground station on sysid 200: ignored, never a vehicle
            MAV.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(gcs),
        ]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        try:
            for _ in range(20):
                for data in datagrams:
                    sock.sendto(data, target)
                await asyncio.sleep(service.config.period_s / SPEEDUP)
        finally:
            sock.close()

    flight = await fly(tmp_path, udp=True, during=garbage)
    service = flight.service
    after = service.counters().as_dict()
    assert after["bad_crc"] > before["bad_crc"]
    assert after["truncated"] > before["truncated"]
    assert after["garbage_bytes"] > before["garbage_bytes"]
    assert sorted(service.fleet.vehicles) == [1, 2, 3, 4, 5]
    sent_to = {int(line.split(",")[1]) for line in
               (tmp_path / "run" / "setpoints.csv").read_text().splitlines()[1:]}  # fmt: skip
    assert sent_to == {1, 2, 3, 4, 5}
    assert service.supervisor.phase is SwarmPhase.DONE
    assert flight.min_distance_m >= service.safety.d_safe * service.config.scale
    assert_all_landed(flight)


@pytest.mark.parametrize("on_failure", ["continue", "abort"])
async def test_vehicle_refusing_to_arm(tmp_path: Path, on_failure: str) -> None:
    async def refuse(swarm: Swarm, _service: MissionService) -> None:
        # System id 2: ArduCopter's arm-time safety-switch check fails, its pre-arm checks pass.
        swarm.refuse_arm(1)

    flight = await fly(
        tmp_path,
        mission_changes={"on_failure": on_failure, "arm_timeout_s": 6.0},
        during=refuse,
    )
    service = flight.service
    sup = service.supervisor
    failure = sup.lifecycles[2].failure
    assert failure is not None
    assert failure.startswith("arm refused")
    assert "MAV_CMD_COMPONENT_ARM_DISARM -> FAILED" in failure
    assert "vehicle says: 'Arm: Safety Switch'" in failure
    assert any(e.startswith("vehicle 2 FAILED: arm refused") for _, e in service.events)
    if on_failure == "continue":
        assert sup.phase is SwarmPhase.DONE
        _, active = final_coverage(service)
        assert active == 4
        assert_all_landed(flight, expected=4)
    else:
        assert sup.phase is SwarmPhase.ABORTED
        assert "vehicle 2" in (sup.aborted_reason or "")
        for i in range(5):
            assert not flight.swarm.truth(i).flying
            assert not flight.swarm.truth(i).armed
