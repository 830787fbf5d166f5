"""End to end: vehicles we do not control are kept clear of (safety-filter obstacles).

The real emulator and the live service as in test_live_e2e (free loopback ports, sped-up
clocks). Mid-coverage one vehicle's link is cut for longer than lost_after_s: it is held, then
lost, and its own GCS-loss failsafe lands it; the service keeps the others clear of it (as an
obstacle at its last position, velocity and age, then, once its link is back and it is landing
by itself, as a fresh one) while they re-cover its area. Safety is checked on the emulator's
ground truth over every pair, the landing vehicle included.
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path

import pytest
from test_live_e2e import SPEEDUP, coverage_time, event_time, final_coverage, fly

from groundstation.live.service import MissionService
from groundstation.live.supervisor import SwarmPhase
from sim_vehicle.server import Swarm

# "flights": one at a time (the loadgroup note in pyproject.toml)
pytestmark = [pytest.mark.slow, pytest.mark.asyncio, pytest.mark.xdist_group("flights")]
log = logging.getLogger(__name__)
#: The emulated ArduCopter's acceleration bound, WPNAV_ACCEL and PILOT_ACCEL_Z (2.5 m/s² each:
#: 3.5 m/s² in 3-D), in domain units/s² (10 m per unit).
EMULATOR_ACCEL = 0.36


async def test_lost_vehicle_is_kept_clear_of_while_its_failsafe_lands_it(tmp_path: Path) -> None:
    seen: dict[str, float] = {"obstacles": 0}

    async def cut_during_coverage(swarm: Swarm, service: MissionService) -> None:
        await coverage_time(service, 4.0)
        swarm.cut_link(1, duration_s=7.0)  # system id 2, robot 1: lost after 3 s
        seen["cut"] = service.clock.now()
        while service.supervisor.phase is SwarmPhase.COVERING:
            tick = service.last_tick
            seen["obstacles"] = max(seen["obstacles"], tick.obstacles)
            if tick.obstacles and "first_obstacle" not in seen:
                seen["first_obstacle"] = service.clock.now()
            await asyncio.sleep(service.config.period_s / SPEEDUP)

    flight = await fly(
        tmp_path,
        safety_changes={"obstacle_accel": EMULATOR_ACCEL},
        swarm_changes={"gcs_failsafe": "land", "params": {"FS_GCS_TIMEOUT": 2.0}},
        during=cut_during_coverage,
    )
    service = flight.service
    sup = service.supervisor
    assert sup.phase is SwarmPhase.DONE, sup.status()
    lost = event_time(service, "vehicle 2 telemetry lost") - seen["cut"]
    assert lost <= service.config.lost_after_s + 2 * service.config.period_s
    assert seen["obstacles"] == 1
    assert seen["first_obstacle"] - seen["cut"] <= lost + 2 * service.config.period_s
    assert not flight.swarm.truth(1).armed  # its failsafe landed it
    H, active = final_coverage(service)
    assert active == 4  # the others re-covered its area
    d_safe_m = service.safety.d_safe * service.config.scale
    # Robot-ticks on the slack fallback near the lost vehicle: its margin grows at a·τ, faster
    # than a robot can fly once τ > max_speed/a (0.55 s here), until it is forgotten or fresh.
    fallback = service.loop.filter.counters.obstacle_infeasible
    log.info("closest pair %.3f m (d_safe %.2f m); H = %.6f with 4; obstacle fallback %d",
             flight.min_distance_m, d_safe_m, H, fallback)  # fmt: skip
    assert flight.min_distance_m >= d_safe_m, flight.min_distance_m
    assert service.loop.nonfinite_total == 0
