"""The console in a real browser: Chromium from the distribution's packages, driven headless by
Playwright, against the live service flying the real emulator, and against a recorded run.

`make test` installs Chromium when it is missing (apt-get install chromium). With
CONSOLE_SCREENSHOT=PATH the live test also saves its screenshot there (the README's picture).
"""

from __future__ import annotations

import asyncio
import csv
import math
import os
import shutil
from pathlib import Path

import pytest
from flights import SPEEDUP, WALL_TIMEOUT_S, fly, mission_phase
from playwright.async_api import Page, async_playwright
from playwright.async_api import TimeoutError as PlaywrightTimeout

from groundstation.console.access import Access
from groundstation.console.live import LiveSource
from groundstation.console.replay import ReplaySource
from groundstation.console.server import ConsoleServer
from groundstation.live.service import MissionService
from groundstation.live.supervisor import SwarmPhase
from sim_vehicle.server import Swarm

pytestmark = [pytest.mark.slow, pytest.mark.solo, pytest.mark.asyncio,
              pytest.mark.xdist_group("flights")]  # fmt: skip
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
TIMEOUT_MS = 30_000
# A new density for the page's file field: one mode north of the centre.
CLUE = """[density]
kind = "gaussian_mixture"
means = [[0.3, 0.4]]
covariances = [[[0.15, 0.0], [0.0, 0.15]]]
weights = [1.0]
"""


def chromium() -> str:
    assert CHROMIUM, "no Chromium: apt-get install chromium (`make test` installs it)"
    return CHROMIUM


async def markers(page: Page) -> dict[int, tuple[float, float]]:
    """Each vehicle marker's position as the page placed it (domain units)."""
    return await page.evaluate(
        """() => Object.fromEntries([...document.querySelectorAll('#map .vehicle')]
             .map(g => [g.dataset.id, [+g.dataset.x, +g.dataset.y]]))"""
    )


async def answered(page: Page, text: str) -> None:
    """Wait until the page's answer line shows ``text``; a timeout names what it shows."""
    try:
        await page.wait_for_function(
            f"document.getElementById('answer').textContent.includes({text!r})",
            timeout=TIMEOUT_MS,
        )
    except PlaywrightTimeout:
        shown = await page.text_content("#answer")
        raise AssertionError(f"no {text!r} answer; the page shows {shown!r}") from None


async def test_the_live_page_during_an_emulated_flight(tmp_path: Path) -> None:
    seen: dict[str, object] = {}

    async def browse(swarm: Swarm, service: MissionService) -> None:
        server = ConsoleServer(LiveSource(service), Access.generated())
        await server.start()
        try:
            async with async_playwright() as p:
                browser = await p.chromium.launch(executable_path=chromium(), args=["--no-sandbox"])
                # bypass_csp: Playwright's waits evaluate strings, which the page's CSP forbids
                context = await browser.new_context(
                    viewport={"width": 1400, "height": 900}, bypass_csp=True
                )
                page = await context.new_page()
                await page.goto(server.url)
                await page.wait_for_function(
                    "document.querySelectorAll('#map .vehicle').length === 5", timeout=TIMEOUT_MS
                )
                await mission_phase(service, SwarmPhase.COVERING, WALL_TIMEOUT_S)
                before = await markers(page)
                h_before = await page.evaluate("window.consoleState.last.H")
                await asyncio.sleep(8.0 / SPEEDUP)  # 8 mission seconds of coverage
                after = await markers(page)
                seen["moved"] = sum(
                    math.dist(before[k], after[k]) > 0.05 for k in before if k in after
                )
                seen["H"] = (h_before, await page.evaluate("window.consoleState.last.H"))
                seen["chart_points"] = len(
                    (await page.get_attribute("#chart-H polyline.series", "points")).split()
                )
                seen["count"] = len(after)

                # A new density from the page's file field: the map shows it, and the vehicles
                # are drawn again on the redrawn map.
                heat_before = await page.get_attribute("#map image", "href")
                clue = tmp_path / "clue.toml"
                clue.write_text(CLUE)
                await page.fill("#density-file", str(clue))
                await page.click("#density-form button[type=submit]")
                await answered(page, "ok: density")
                await page.wait_for_function(
                    "window.consoleState.scene.density_version === 1", timeout=TIMEOUT_MS
                )
                seen["heat_changed"] = heat_before != await page.get_attribute("#map image", "href")
                await page.wait_for_function(
                    "document.querySelectorAll('#map .vehicle').length === 5", timeout=TIMEOUT_MS
                )
                seen["redrawn"] = await markers(page)

                # A page with a wrong token: read-only, and its command is refused.
                wrong = await context.new_page()
                await wrong.goto(server.url.split("?")[0] + "?token=not-the-token-at-all")
                await wrong.wait_for_selector("#access.bad", timeout=TIMEOUT_MS)
                seen["wrong_disabled"] = await wrong.is_disabled("button[data-command=pause]")
                await wrong.evaluate("window.consoleSend({type: 'command', command: 'pause'})")
                await answered(wrong, "refused")
                seen["paused_by_wrong"] = service.supervisor.paused

                # Pause from the operator's page: the vehicles hover, on the emulator's truth.
                await page.click("button[data-command=pause]")
                await answered(page, "ok: paused")
                paused_at = service.clock.now()
                while service.clock.now() < paused_at + 3.0:
                    await asyncio.sleep(0.02)
                seen["hover_speed"] = max(
                    math.hypot(*swarm.truth(i).vel_ned[:2]) for i in range(swarm.count)
                )
                seen["phase_text"] = await page.text_content("#phase")
                await page.click("button[data-command=resume]")
                await answered(page, "ok: resumed")
                await asyncio.sleep(4.0 / SPEEDUP)

                shot = tmp_path / "console.png"
                await page.screenshot(path=str(shot), full_page=True)
                if target := os.environ.get("CONSOLE_SCREENSHOT"):
                    shutil.copy(shot, target)
                seen["screenshot"] = shot.stat().st_size
                await browser.close()
        finally:
            await server.close()

    # Convergence held 30 s (6 s of wall time) rather than 5: the page's steps take a few
    # seconds each, and a mission that ends refuses `density` and `pause`.
    flight = await fly(tmp_path, during=browse, mission_changes={"converge_hold_s": 30.0})
    assert flight.service.supervisor.phase is SwarmPhase.DONE
    assert seen["count"] == 5
    assert seen["moved"] >= 3  # markers follow the vehicles
    h0, h1 = seen["H"]
    assert h1 > h0  # H rises during coverage, as the page shows it
    assert seen["chart_points"] > 20
    assert seen["wrong_disabled"] is True
    assert seen["paused_by_wrong"] is False
    assert "paused" in seen["phase_text"]
    assert seen["hover_speed"] < 0.15  # m/s, every vehicle, on the emulator's truth
    assert seen["heat_changed"] is True
    assert len(seen["redrawn"]) == 5
    assert seen["screenshot"] > 10_000


async def test_seeking_a_replay_puts_the_vehicles_where_states_csv_has_them(
    recorded_run: Path,
) -> None:
    rows = list(csv.DictReader((recorded_run / "states.csv").open()))
    source = ReplaySource(recorded_run)
    server = ConsoleServer(source, Access.generated())
    await server.start()
    t0, t1 = source.span
    try:
        async with async_playwright() as p:
            browser = await p.chromium.launch(executable_path=chromium(), args=["--no-sandbox"])
            page = await (await browser.new_context(bypass_csp=True)).new_page()
            await page.goto(server.url)
            await page.wait_for_selector("#replay:not([hidden])", timeout=TIMEOUT_MS)
            await page.click("#play")  # pause
            await page.wait_for_function("!window.consoleState.last.playing", timeout=TIMEOUT_MS)
            for target in (t0 + 0.35 * (t1 - t0), t0 + 0.8 * (t1 - t0)):
                await page.eval_on_selector(
                    "#seek",
                    "(el, t) => { el.value = t; el.dispatchEvent(new Event('input')); }",
                    target,
                )
                await page.wait_for_function(
                    f"Math.abs(window.consoleState.last.t - {target}) < 0.1", timeout=TIMEOUT_MS
                )
                shown = await markers(page)
                t_shown = await page.evaluate("window.consoleState.last.t")
                assert len(shown) == 5
                # The frame's t is rounded to 0.01 s: a row within half of that may be on
                # either side of the playhead.
                for sysid, (x, y) in shown.items():
                    mine = [
                        r for r in rows if r["sysid"] == sysid and float(r["t"]) <= t_shown + 0.005
                    ]
                    near = mine[-2:] if float(mine[-1]["t"]) > t_shown - 0.005 else mine[-1:]
                    placed = [(float(r["x"]), float(r["y"])) for r in near]
                    assert any(math.dist((x, y), q) <= 1e-4 for q in placed), (sysid, x, y, placed)
            await browser.close()
    finally:
        await server.close()
