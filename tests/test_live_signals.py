"""`groundstation run` stopped as a service is stopped: SIGTERM mid-coverage, as systemd, docker
or a supervisor sends it. The service runs as its own process (the real command line) against
the emulator in this test's process, so the vehicles are judged on the emulator's truth.
"""

from __future__ import annotations

import asyncio
import re
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest
from flights import BOOT_S, SCENARIO, SPEEDUP

from sim_vehicle.config import SwarmConfig
from sim_vehicle.server import Swarm

pytestmark = [pytest.mark.slow, pytest.mark.asyncio, pytest.mark.xdist_group("flights")]


def mission_file(tmp_path: Path, swarm: Swarm) -> Path:
    endpoints = ", ".join(f'"tcp:127.0.0.1:{swarm.endpoints(i).tcp[1]}"' for i in range(5))
    text = re.sub(r"vehicles = \[[^\]]*\]", f"vehicles = [{endpoints}]", SCENARIO.read_text())
    path = tmp_path / "mission.toml"
    path.write_text(text)
    return path


async def wait_for(path: Path, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not (path.exists() and text in path.read_text()):
        assert time.monotonic() < deadline, f"{text!r} not in {path} within {timeout_s} s"
        await asyncio.sleep(0.05)


async def run_until_covering(tmp_path: Path, swarm: Swarm):
    exe = shutil.which("groundstation", path=str(Path(sys.executable).parent))
    out = tmp_path / "run"
    proc = await asyncio.create_subprocess_exec(
        exe, "run", str(mission_file(tmp_path, swarm)), "--out", str(out), "--no-table",
        "--speedup", str(SPEEDUP),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    await wait_for(out / "events.log", "mission phase: covering", 60.0)
    await asyncio.sleep(2.0 / SPEEDUP * 5)  # some coverage
    return proc, out


def flying(swarm: Swarm) -> int:
    return sum(swarm.truth(i).flying for i in range(swarm.count))


@pytest.mark.parametrize("signals", [1, 2])
async def test_sigterm_lands_everyone_and_a_second_one_stops_at_once(
    tmp_path: Path, signals: int
) -> None:
    config = SwarmConfig(count=5, tcp_base=0, speedup=SPEEDUP, boot_time_s=BOOT_S, seed=3,
                         origin=(-35.363262, 149.165237, 584.0))  # fmt: skip
    async with Swarm(config) as swarm:
        proc, out = await run_until_covering(tmp_path, swarm)
        assert flying(swarm) == 5
        proc.send_signal(signal.SIGTERM)
        if signals == 2:
            await wait_for(out / "events.log", "SIGTERM: landing everyone", 5.0)
            sent = time.monotonic()
            proc.send_signal(signal.SIGTERM)
        status = await asyncio.wait_for(proc.wait(), 60.0)
        stderr = (await proc.stderr.read()).decode()
        events = (out / "events.log").read_text()
        still_flying = flying(swarm)
    assert "SIGTERM: landing (SIGTERM again stops at once)" in stderr
    assert "SIGTERM: landing everyone" in events
    assert "operator: land all" in events
    states = (out / "states.csv").read_text().splitlines()
    assert len(states) > 100  # the run folder is complete either way
    if signals == 1:
        assert status == 0, stderr  # the managed landing finished: mission done
        assert still_flying == 0  # every vehicle landed, on the emulator's truth
        assert "mission phase: done" in events
        assert all(line.split(",")[3] == "landed" for line in states[-5:])
    else:
        assert time.monotonic() - sent < 2.0  # it stopped at once ...
        assert "SIGTERM again: stopping now; the vehicles follow their own failsafes" in stderr
        assert "SIGTERM again: stopping now" in events
        assert still_flying > 0  # ... and did not wait for the vehicles
        assert status == 1


async def test_sigterm_lands_the_demo_swarm(tmp_path: Path) -> None:
    """`demo` embeds the emulator: the landing is judged on its run folder (the vehicles' own
    reports) and its exit status, the mission ended as done."""
    exe = shutil.which("groundstation", path=str(Path(sys.executable).parent))
    out = tmp_path / "demo"
    proc = await asyncio.create_subprocess_exec(
        exe, "demo", "--no-table", "--speedup", str(SPEEDUP), "--out", str(out),
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE,
    )  # fmt: skip
    await wait_for(out / "events.log", "mission phase: covering", 60.0)
    await asyncio.sleep(2.0)  # some coverage, so that the figures have something to show
    proc.send_signal(signal.SIGTERM)
    status = await asyncio.wait_for(proc.wait(), 60.0)
    stderr = (await proc.stderr.read()).decode()
    events = (out / "events.log").read_text()
    assert status == 0, stderr
    assert (out / "coverage.png").is_file()
    assert "SIGTERM: landing everyone" in events
    assert "mission phase: done" in events
    for sysid in range(1, 6):
        assert f"vehicle {sysid} landed and disarmed" in events
