"""`density FILE` in flight against the emulator: a file that does not load is refused and
nothing changes; one that loads is flown from that instant, H_max changes in metrics.csv (marked
by the density's version), H is again non-decreasing (Proposition 1) and the swarm re-converges
to what the offline simulation reaches from the same positions."""

from __future__ import annotations

import asyncio
import csv
import dataclasses
import json
import logging
from pathlib import Path

import aiohttp
import numpy as np
import pytest
from flights import SPEEDUP, fly, mission_phase
from test_console import receive

from groundstation.config.density_file import load_density
from groundstation.config.live import load_live
from groundstation.console.access import Access
from groundstation.console.live import LiveSource
from groundstation.console.replay import ReplaySource
from groundstation.console.server import ConsoleServer
from groundstation.coverage.engine import evaluate
from groundstation.live.figures import plot_run
from groundstation.live.supervisor import SwarmPhase
from groundstation.offline.simulate import FilteredVelocity, simulate
from groundstation.safety import SafetyFilter

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("flights")]
log = logging.getLogger(__name__)
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"
# All the mass on one mode, north of the domain's centre: the swarm must move to it.
NEW = """[density]
kind = "gaussian_mixture"
means = [[0.3, 0.4]]
covariances = [[[0.15, 0.0], [0.0, 0.15]]]
weights = [1.0]
"""


async def _replay_client_sees_the_switch(replay: ReplaySource, switch_t: float) -> None:
    console = ConsoleServer(replay, Access("a-token-of-sixteen+"))
    await console.start()
    try:
        async with (
            aiohttp.ClientSession() as http,
            http.ws_connect(f"http://127.0.0.1:{console.port}/ws") as ws,
        ):
            assert (await receive(ws, "scene"))["density_version"] == 0
            await ws.send_str(json.dumps({"type": "replay", "action": "seek", "value": switch_t}))
            assert (await receive(ws, "scene"))["density_version"] == 1
    finally:
        await console.close()


def test_density_change_in_flight(tmp_path: Path) -> None:
    good, bad = tmp_path / "clue.toml", tmp_path / "broken.toml"
    good.write_text(NEW)
    bad.write_text(NEW.replace("weights = [1.0]", "weights = [-1.0]"))
    answers: dict[str, str] = {}
    switch: dict[str, object] = {}
    scenes: list[dict] = []

    async def operator(_swarm, service) -> None:
        console = ConsoleServer(LiveSource(service), Access("a-token-of-sixteen+"))
        await console.start()
        try:
            async with (
                aiohttp.ClientSession() as http,
                http.ws_connect(f"http://127.0.0.1:{console.port}/ws") as ws,
            ):
                scenes.append(await receive(ws, "scene"))
                await mission_phase(service, SwarmPhase.COVERING, 30.0)
                await asyncio.sleep(8.0 / SPEEDUP)  # 8 mission seconds into the coverage
                answers["bad"] = service.operator(f"density {bad}")
                answers["missing"] = service.operator(f"density {tmp_path / 'none.geojson'}")
                tick = service.last_tick
                switch["t"] = service.clock.now()
                switch["positions"] = tick.pos_domain.copy()
                answers["good"] = service.operator(f"density {good}")
                # A console that is open sees the new density's map.
                scenes.append(await receive(ws, "scene", timeout=10.0))
        finally:
            await console.close()

    flight = asyncio.run(fly(tmp_path, during=operator))
    service = flight.service
    assert service.supervisor.phase is SwarmPhase.DONE
    log.info("answers %s", answers)
    refusal = f"error: density {bad} refused, the mission goes on unchanged: "
    assert answers["bad"].startswith(refusal + "density.weights: must not be negative")
    assert answers["missing"].startswith("error: density ")
    assert "not found" in answers["missing"]
    assert answers["good"].startswith(f"ok: density {good}: H_max ")

    events = (tmp_path / "run" / "events.log").read_text()
    assert f"density {bad} refused" in events
    assert f"density: {good} replaces the density (version 1)" in events
    with (tmp_path / "run" / "metrics.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["mode"] == "cover"]
    t = np.array([float(r["t"]) for r in rows])
    H = np.array([float(r["H"]) for r in rows])
    h_max = np.array([float(r["H_max"]) for r in rows])
    version = np.array([int(r["density"]) for r in rows])
    scenario, _, safety = load_live(SCENARIO)
    new = load_density(good, scenario)
    problem_new = dataclasses.replace(scenario.problem, density=new)
    before, after = version == 0, version == 1
    assert before.any()
    assert after.any()
    assert np.all(t[before] < t[after].min())
    np.testing.assert_allclose(h_max[before], evaluate(scenario.problem, np.zeros((0, 3))).H_max)
    np.testing.assert_allclose(h_max[after], evaluate(problem_new, np.zeros((0, 3))).H_max)
    # Proposition 1 from the switch: H never falls by more than the tracking noise of real
    # vehicles (0.5 % of H_max) below its running maximum.
    Ha = H[after]
    drop = float(np.max(np.maximum.accumulate(Ha) - Ha))
    log.info("after the switch: H %.4f -> %.4f, largest drop %.5f (H_max %.4f)", Ha[0], Ha[-1],
             drop, h_max[after][0])  # fmt: skip
    assert drop <= 0.005 * h_max[after][0]
    assert Ha[-1] > Ha[0] + 0.05 * h_max[after][0]
    converged = [t_ for t_, text in service.events if text.startswith("converged")]
    assert converged
    assert converged[-1] > switch["t"]
    # The offline simulation from the positions at the switch reaches the same H.
    x0 = np.asarray(switch["positions"])
    x0 = x0[np.all(np.isfinite(x0), axis=1)]
    dt = 0.05
    flt = SafetyFilter(safety, problem_new.domain, period_s=dt)

    def velocity(x: np.ndarray, u: np.ndarray) -> FilteredVelocity:
        return FilteredVelocity(flt.filter(x, u, problem_new.radius(x[:, 2])).u_safe)

    offline = simulate(problem_new, x0, duration=90.0, dt=dt, velocity_filter=velocity)
    log.info("H live %.6f, offline from the switch %.6f", Ha[-1], offline.H[-1])
    assert abs(Ha[-1] - offline.H[-1]) <= 0.03 * offline.H[-1]
    assert flight.min_distance_m >= safety.d_safe * 10.0
    # The console's scene was sent again with the new density (one change: one new scene).
    first, second = scenes
    assert (first["density_version"], second["density_version"]) == (0, 1)
    assert second["H_max"] == pytest.approx(h_max[after][0])
    grid = np.array(second["grid"]["values"]).reshape(second["grid"]["rows"], -1)
    assert grid.max() == 1.0
    assert np.abs(grid - np.array(first["grid"]["values"]).reshape(grid.shape)).max() > 0.5
    # A replay of the run folder shows each density from its switch on, also to a client.
    replay = ReplaySource(tmp_path / "run")
    assert replay.scene(float(t[before][-1]))["density_version"] == 0
    assert replay.scene(float(t[after][0]))["grid"] == second["grid"]
    asyncio.run(_replay_client_sees_the_switch(replay, float(t[after][0])))
    # The figures draw the density flown last (the run folder's copy) and mark the change.
    assert (tmp_path / "run" / "density-1.toml").read_text() == NEW
    coverage_png, metrics_png = plot_run(tmp_path / "run")
    assert coverage_png.stat().st_size > 10_000
    assert metrics_png.stat().st_size > 10_000
