"""The live service flies a polygon search area with a keep-out zone and mixed cameras against
the emulator (scenarios/hillside-search.toml), checked on the emulator's ground truth."""

from __future__ import annotations

import asyncio
import csv
import dataclasses
import logging
from pathlib import Path

import numpy as np
import pytest
from flights import fly
from polygon_reference import edge_distance

from groundstation.config.live import load_live
from groundstation.coverage.engine import evaluate
from groundstation.live.figures import plot_run
from groundstation.live.supervisor import SwarmPhase
from groundstation.offline.simulate import FilteredVelocity, simulate
from groundstation.safety import SafetyFilter
from groundstation.vehicles.frames import MissionFrame

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("flights")]
log = logging.getLogger(__name__)
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "hillside-search.toml"


# PX4 as SITL with SIH flew it: its velocity estimate off by a slowly varying 0.25 m/s per axis
# (the vehicle flies that much off its command) and its home altitude jumping in flight. On SIH
# the swarm held to the fence on its reports came 0.53 m inside a 2.5 m fence, until the wall rows
# took each vehicle's clearance (2026-12-20).
SIH = {"alt_jitter_m": 1.3, "velocity_bias_m_s": 0.25}


@pytest.mark.parametrize(("flavour", "swarm_changes"), [("ardupilot", {}), ("px4", SIH)])
def test_the_hillside_search_stays_in_its_fence_and_reaches_the_offline_result(
    tmp_path, flavour: str, swarm_changes: dict
) -> None:
    scenario, mission, safety = load_live(SCENARIO)
    domain = scenario.problem.domain
    frame = MissionFrame(*mission.origin, mission.scale)
    samples: list[np.ndarray] = []

    async def watch(swarm, service) -> None:
        while service.supervisor.phase is not SwarmPhase.DONE:
            truths = [swarm.truth(i) for i in range(swarm.count)]
            up = [t for t in truths if t.flying]
            if up:
                enu = frame.enu_from_geodetic(np.array([t.lat_deg for t in up]),
                                              np.array([t.lon_deg for t in up]),
                                              np.zeros(len(up)))  # fmt: skip
                samples.append(frame.domain_from_enu(enu)[:, :2])
            await asyncio.sleep(0.01)

    # A 2.5 m fence, wider than the file's 1 m, so that the swarm presses on it.
    fence_m = 2.5
    safety = dataclasses.replace(safety, fence_margin=fence_m / mission.scale)
    changes = {"fence_margin": safety.fence_margin}
    flight = asyncio.run(fly(tmp_path, flavour=flavour, scenario_path=SCENARIO, during=watch,
                             safety_changes=changes, swarm_changes=swarm_changes))  # fmt: skip
    assert flight.service.supervisor.phase is SwarmPhase.DONE
    xy = np.concatenate(samples)
    inside = domain.contains(xy)
    closest = float(edge_distance(domain, xy).min()) * mission.scale
    log.info("%d truth samples; closest to an edge or the pond %.2f m (fence %.1f m); closest "
             "pair %.2f m", len(xy), closest, safety.fence_margin * mission.scale,
             flight.min_distance_m)  # fmt: skip
    assert inside.all(), xy[~inside]
    # On the truth: each vehicle's clearance (≤ max_position_error_m) covers what its reports
    # and its tracking miss; and the swarm presses on the fence (the optimum lies beyond it).
    assert fence_m <= closest <= fence_m + mission.max_position_error_m
    assert flight.min_distance_m >= safety.d_safe * mission.scale
    # The live end is an optimum: the offline flow (eq. 9 through the filter) from where the swarm
    # stopped gains almost nothing. H has several local maxima here (1.221 and 1.267 from the
    # scenario's starts), and which one the swarm reaches depends on how it tracks its commands
    # (PX4's velocity bias) and on where staging stopped (a start may lie inside the live fence:
    # fence_margin plus the tracking margin and the clearance); both are close to the best.
    dt = 0.05
    flt = SafetyFilter(safety, domain, period_s=dt)
    problem = scenario.problem

    def velocity(x: np.ndarray, u: np.ndarray) -> FilteredVelocity:
        return FilteredVelocity(flt.filter(x, u, problem.radius(x[:, 2])).u_safe)

    with (tmp_path / "run" / "metrics.csv").open() as f:
        cover = [r for r in csv.DictReader(f) if r["mode"] == "cover"]
    ended, H_live = float(cover[-1]["t"]), float(cover[-1]["H"])
    with (tmp_path / "run" / "setpoints.csv").open() as f:
        last = {int(r["robot"]): [float(r[c]) for c in "xyz"]
                for r in csv.DictReader(f) if float(r["t"]) == ended}  # fmt: skip
    assert sorted(last) == list(range(len(scenario.positions)))
    end = np.array([last[k] for k in sorted(last)])
    onward = simulate(problem, end, duration=60.0, dt=dt, velocity_filter=velocity)
    best = simulate(problem, scenario.positions, duration=90.0, dt=dt, velocity_filter=velocity)
    log.info("H live %.6f; offline onward from there %.6f; offline from the starts %.6f", H_live,
             onward.H[-1], best.H[-1])  # fmt: skip
    assert onward.H[-1] <= 1.01 * H_live
    assert H_live >= 0.95 * best.H[-1]
    coverage_png, _ = plot_run(tmp_path / "run")
    assert coverage_png.stat().st_size > 10_000
    assert evaluate(problem, best.positions[-1]).H == pytest.approx(best.H[-1])
