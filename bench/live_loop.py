"""Benchmark: the live service flying N emulated vehicles at 10 Hz, emulator in another process.

    python -m bench.live_loop --counts 10 50 100 250 [--window 20]

For each N: `sim-vehicle --count N --udp-out 127.0.0.1:PORT` runs in its own process (real time,
speedup 1) and the service discovers the N vehicles on one UDP port, launches them and covers a
uniform square domain sized to the swarm (homes 15 m apart, 10 m per domain unit, no staging:
about 6 overlapping neighbours per vehicle, as in the coverage benchmark).
Over `--window` seconds of coverage it reports the control ticks achieved per second, overruns,
loop latency (last position in -> setpoints out) p50/p99, tick compute time p99, telemetry in and
setpoints out per second, and the service process's CPU share. "Sustains 10 Hz" means at least
9.9 ticks/s with no overrun and every vehicle fresh. Target: N = 100 with p99 ≤ 20 ms.

One MAVLink network holds system ids 1-250, so N ≤ 250 here (see the report for larger N).

    python -m bench.live_loop --counts 100 --web-clients 3

runs each N twice, without and with the operator console and 3 WebSocket clients reading it
from another process (`bench.console_clients`). Target: the tick's latency p99 with clients
within 10 % of the run without; the service CPU difference is what the stream costs.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from groundstation.config.scenario import load_scenario
from groundstation.console.access import Access
from groundstation.console.live import LiveSource
from groundstation.console.server import ConsoleServer
from groundstation.live.service import MissionService, ServiceOptions
from groundstation.live.supervisor import SwarmPhase

ORIGIN = (-35.363262, 149.165237, 584.0)
SPACING_M = 15.0  # homes this far apart: about 6 overlapping neighbours each in coverage
SCALE = 10.0


def scenario_text(n: int) -> str:
    cols = math.ceil(math.sqrt(n))
    half = cols * SPACING_M / SCALE / 2 + 1.0
    robots = "".join(f"[[robots]]\nposition = [0.0, 0.0, {0.3 + 0.02 * (k % 5):.2f}]\n"
                     for k in range(n))  # fmt: skip
    return f"""
[domain]
x = [{-half}, {half}]
y = [{-half}, {half}]
[density]
kind = "uniform"
[sensing]
half_angle_deg = 35.0
model = "inverse_square_ref"
reference_altitude = 1.0
[safety]
d_safe = 0.25
alpha_gain = 1.0
max_speed = 0.2
max_climb = 0.1
z_max = 3.0
[mission]
origin = [{ORIGIN[0]}, {ORIGIN[1]}, {ORIGIN[2]}]
scale = {SCALE}
discover = "udpin:127.0.0.1:0"
count = {n}
stage = false
healthy_timeout_s = 60.0
max_coverage_s = 3600.0
{robots}"""


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


async def measure(n: int, window_s: float, workdir: Path, clients: int = 0) -> dict[str, float]:
    path = workdir / f"bench-{n}.toml"
    path.write_text(scenario_text(n))
    scenario = load_scenario(path)
    assert scenario.mission is not None
    service = MissionService(
        scenario, scenario.mission, scenario.safety, ServiceOptions(out_dir=workdir / f"run-{n}")
    )
    console = None
    if clients:  # the operator console, read by `clients` WebSocket clients in another process
        console = ConsoleServer(LiveSource(service), Access.generated())
        await console.start()
    run = asyncio.create_task(service.run())
    await service.started.wait()
    port = service.links[0].local_address[1]
    emulator = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.cli", "--count", str(n), "--no-tcp",
         "--udp-out", f"127.0.0.1:{port}", "--boot-time", "2", "--spacing", str(SPACING_M),
         "--origin=" + ",".join(map(str, ORIGIN)), "--seed", "1"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 120.0
        while service.supervisor.phase is not SwarmPhase.COVERING:
            if loop.time() > deadline or run.done():
                raise RuntimeError(f"N={n}: no coverage: {service.supervisor.status()[:300]}")
            await asyncio.sleep(0.1)
        readers = None
        if console is not None:
            readers = subprocess.Popen(
                [sys.executable, "-m", "bench.console_clients", console.url, str(clients),
                 str(window_s)], stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            await asyncio.sleep(1.0)  # connected and reading before the window opens
        stats = service.stats
        k0, over0, sent0 = len(stats.latency_ms), stats.overruns, stats.setpoints_sent
        late0 = stats.deadline_ticks
        rx0 = sum(s.frames_in for s in service.network.link_stats.values())
        t0, c0 = time.perf_counter(), cpu_s()
        fresh_min = n
        while time.perf_counter() - t0 < window_s:
            await asyncio.sleep(0.1)
            if service.last_tick is not None:
                fresh_min = min(fresh_min, int((service.last_tick.health == 0).sum()))
        elapsed, cpu = time.perf_counter() - t0, cpu_s() - c0
        latency = np.array(stats.latency_ms[k0:])
        compute = np.array(stats.compute_ms[k0:])
        rx = sum(s.frames_in for s in service.network.link_stats.values()) - rx0
        frames_per_s = math.nan
        if readers is not None:
            out, _ = await asyncio.get_running_loop().run_in_executor(None, readers.communicate)
            frames_per_s = min(json.loads(out)["frames_per_s"])
        return {
            "N": n,
            "ticks_per_s": len(latency) / elapsed,
            "overruns": stats.overruns - over0,
            "latency_p50_ms": float(np.percentile(latency, 50)),
            "latency_p99_ms": float(np.percentile(latency, 99)),
            "compute_p99_ms": float(np.percentile(compute, 99)),
            "telemetry_in_per_s": rx / elapsed,
            "setpoints_out_per_s": (stats.setpoints_sent - sent0) / elapsed,
            "service_cpu_pct": 100.0 * cpu / elapsed,
            "fresh_min": fresh_min,
            "deadline_ticks": stats.deadline_ticks - late0,
            "clients": clients,
            "client_frames_per_s": frames_per_s,
        }
    finally:
        emulator.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            emulator.wait(5)
        run.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await run
        if console is not None:
            await console.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[10, 50, 100, 250])
    parser.add_argument("--window", type=float, default=20.0, help="seconds of coverage measured")
    parser.add_argument(
        "--web-clients", type=int, default=0, metavar="K",
        help="also run each N with the console and K WebSocket clients reading it",
    )  # fmt: skip
    args = parser.parse_args()
    print(f"cpus: {os.cpu_count()}  python {sys.version.split()[0]}")
    header = ("N", "ticks/s", "overruns", "lat p50 ms", "lat p99 ms", "tick p99 ms",
              "telemetry/s", "setpoints/s", "service CPU %", "fresh min", "10 Hz", "clients",
              "frames/s each")  # fmt: skip
    print(" | ".join(header))
    with tempfile.TemporaryDirectory() as tmp:
        runs = [(n, k) for n in args.counts for k in sorted({0, args.web_clients})]
        for n, k in runs:
            r = asyncio.run(measure(n, args.window, Path(tmp), k))
            sustained = r["ticks_per_s"] >= 9.9 and r["overruns"] == 0 and r["fresh_min"] == n
            print(" | ".join([
                f"{n}", f"{r['ticks_per_s']:.2f}", f"{r['overruns']}",
                f"{r['latency_p50_ms']:.1f}", f"{r['latency_p99_ms']:.1f}",
                f"{r['compute_p99_ms']:.1f}", f"{r['telemetry_in_per_s']:.0f}",
                f"{r['setpoints_out_per_s']:.0f}", f"{r['service_cpu_pct']:.0f}",
                f"{r['fresh_min']}", "yes" if sustained else "no", f"{k}",
                f"{r['client_frames_per_s']:.1f}" if k else "–",
            ]), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
