"""One emulated flight of scenarios/paper-live.toml: the live service against the real emulator.

The emulated swarm (sim_vehicle.Swarm, TCP or UDP on free loopback ports) and the service run in
one event loop, both on clocks sped up by SPEEDUP: all rates and timeouts keep their meaning in
mission seconds, and a flight of ~60 mission seconds takes a few wall seconds. The emulator's
boot time is shortened to BOOT_S (real SITL needs ~45 s), the rest is as shipped. `Flight`
carries the closest approach on the emulator's ground truth, not on what the service believes.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from swarm_truth import closest_flying_pair

from groundstation.config.live import load_live
from groundstation.live.service import MissionService, ServiceOptions
from groundstation.live.supervisor import SwarmPhase
from groundstation.vehicles.frames import MissionFrame
from protocols.mavlink.link import Endpoint
from sim_vehicle.config import SwarmConfig
from sim_vehicle.server import Swarm

log = logging.getLogger(__name__)
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"
SPEEDUP = 5.0
BOOT_S = 2.0
WALL_TIMEOUT_S = 90.0


@dataclass
class Flight:
    service: MissionService
    swarm: Swarm
    min_distance_m: float  # over every pair of airborne vehicles, on the emulator's truth
    spoofed_seen: bool = False


async def _watch_distances(swarm: Swarm, frame: MissionFrame, out: list[float]) -> None:
    while True:
        pair = closest_flying_pair(swarm, frame)
        if pair is not None:
            out.append(pair.distance_m)
        await asyncio.sleep(0.005)


async def fly(
    tmp_path: Path,
    *,
    flavour: str = "ardupilot",
    seed: int = 1,
    mission_changes: dict | None = None,
    safety_changes: dict | None = None,
    swarm_changes: dict | None = None,
    option_changes: dict | None = None,
    during: Callable[[Swarm, MissionService], Awaitable[None]] | None = None,
    udp: bool = False,
    setup: Callable[[Swarm], None] | None = None,
    scenario_path: Path = SCENARIO,
) -> Flight:
    """Fly the mission once; returns when the service has ended (or fails the test on timeout).
    ``setup(swarm)`` runs once the emulator has started, before the service does."""
    log.info("emulator seed %d", seed)
    scenario, mission, safety = load_live(scenario_path)
    mission = dataclasses.replace(mission, **(mission_changes or {}))
    safety = dataclasses.replace(safety, **(safety_changes or {}))
    service_box: list[MissionService] = []
    distances: list[float] = []
    frame = MissionFrame(*mission.origin, mission.scale)

    def options() -> ServiceOptions:
        return ServiceOptions(out_dir=tmp_path / "run", speedup=SPEEDUP, control_port=0,
                              **(option_changes or {}))  # fmt: skip

    swarm_config = {"count": 5, "flavour": flavour, "tcp_base": 0, "speedup": SPEEDUP,
                    "boot_time_s": BOOT_S, "seed": seed, "origin": mission.origin}  # fmt: skip
    swarm_config.update(swarm_changes or {})

    async def main() -> Flight:
        if udp:
            mission_udp = dataclasses.replace(mission, vehicles=(), discover="udpin:127.0.0.1:0")
            service = MissionService(scenario, mission_udp, safety, options())
            run = asyncio.create_task(service.run())
            await asyncio.wait_for(service.started.wait(), 5)
            port = service.links[0].local_address[1]
            swarm_config.update(tcp_base=None, udp_out=("127.0.0.1", port))
            swarm = Swarm(SwarmConfig(**swarm_config))
            await swarm.start()
        else:
            swarm = Swarm(SwarmConfig(**swarm_config))
            await swarm.start()
            if setup is not None:
                setup(swarm)
            endpoints = [Endpoint("tcp", *swarm.endpoints(i).tcp) for i in range(5)]
            service = MissionService(scenario, mission, safety, options(), endpoints=endpoints)
            run = asyncio.create_task(service.run())
            await asyncio.wait_for(service.started.wait(), 5)
        service_box.append(service)
        watcher = asyncio.create_task(_watch_distances(swarm, frame, distances))
        extra = asyncio.create_task(during(swarm, service)) if during else None
        try:
            try:
                await asyncio.wait_for(asyncio.shield(run), WALL_TIMEOUT_S)
            except TimeoutError:
                events = "; ".join(f"{t:.1f} {text}" for t, text in service.events[-10:])
                status = service.supervisor.status()
                raise AssertionError(
                    f"not done in {WALL_TIMEOUT_S} s of wall time: {status}; last: {events}"
                ) from None
            if extra is not None:
                await asyncio.wait_for(extra, 5)
        finally:
            for task in (watcher, extra, run):
                if task is not None and not task.done():
                    task.cancel()
            await swarm.stop()
        return Flight(service, swarm, min(distances, default=np.inf))

    return await main()


async def mission_phase(service: MissionService, phase: SwarmPhase, timeout_s: float) -> float:
    """Wait (polling the service's state each tick, no fixed sleep) until the swarm phase."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while service.supervisor.phase is not phase:
        if loop.time() > deadline:
            raise TimeoutError(f"phase {phase.value} not reached: {service.supervisor.status()}")
        await asyncio.sleep(service.config.period_s / SPEEDUP)
    return service.clock.now()
