"""Loading a live mission and running the service in the foreground (what `run` and `demo` share).

Operator input: each line typed on a terminal (or sent to the control socket) is one command:
``start``, ``pause``, ``resume``, ``land``, ``rtl``, ``land N``, ``status``. Ctrl-C once lands
everyone and waits for them; a second Ctrl-C stops the service at once (vehicles then follow
their own failsafes).
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
from collections.abc import Callable
from pathlib import Path

from .config import Scenario, load_scenario
from .configtable import ConfigError
from .mission_config import MissionConfig
from .safety import SafetyConfig
from .safety.config import lag_bound
from .service import MissionService, ServiceOptions
from .supervisor import Supervisor


def load_live(path: Path) -> tuple[Scenario, MissionConfig, SafetyConfig]:
    """The scenario with its [mission] and [safety]; ConfigError if there is no [mission], if
    the safety filter is off (no collision avoidance: offline analysis only), or if a linear
    barrier is too stiff for the vehicles' velocity lag."""
    scenario = load_scenario(path)
    if scenario.mission is None:
        raise ConfigError("mission", f"{path} has no [mission] section (needed to fly it)")
    if scenario.safety.mode == "off":
        raise ConfigError(
            "safety.mode", '"off" has no collision avoidance: offline analysis only, never flown'
        )
    check_barrier_vs_lag(scenario.safety, scenario.mission)
    return scenario, scenario.mission, scenario.safety


def check_barrier_vs_lag(safety: SafetyConfig, mission: MissionConfig) -> None:
    """The filter assumes ẋ = u; a multicopter follows u with a first-order lag τ. Near the
    barrier a linear α makes the gap g beyond the filter's distance (d_safe plus the tracking
    margin) obey τ·g'' + g' + a·g = 0, which overshoots (the pair comes closer than the filter
    keeps it) unless a·τ ≤ 1/4 (damping ratio ≥ 1). That holds for pairs that reach the barrier
    at the rate the filter allows; one that comes into view already closing faster (a new or
    returning neighbour) can still overshoot, by up to τ times the excess speed, which is what
    the tracking margin is for, with the telemetry's age (at 1/(4τ) and a period of age, 3 mm).
    Measured on the emulator's dynamics (tests/test_safety_lag.py): a = 1/s with τ = 0.7 s
    brought a head-on pair to 2.09 m, 0.6 m inside the filter's 2.7 m (0.4 m inside d_safe);
    a = 0.35 held it to 2.699 m. The cubic α has zero slope at the barrier and is not checked
    (its slope further out can exceed 1/(4τ))."""
    if safety.alpha != "linear":
        return
    bound = lag_bound(mission.velocity_lag_s)
    if safety.alpha_gain > bound:
        raise ConfigError(
            "safety.alpha_gain",
            f"{safety.alpha_gain:g}/s is too stiff for mission.velocity_lag_s = "
            f"{mission.velocity_lag_s:g} s: vehicles would overshoot the filter's distance; "
            f"use ≤ {bound:.3g}/s",
        )


async def run_foreground(
    service: MissionService, *, table: bool, on_started: Callable[[], None] | None = None
) -> Supervisor:
    """Run ``service`` with the live table and stdin commands when on a terminal."""
    loop = asyncio.get_running_loop()
    live = None
    if table and sys.stdout.isatty():
        from rich.live import Live

        live = Live(auto_refresh=False)
        live.start()
        service.options.display = lambda renderable: live.update(renderable, refresh=True)
    task = asyncio.create_task(service.run())
    bridge = None
    if service.config.bus is not None:  # [mission.bus]: states, metrics and commands on Zenoh
        from .agent.bridge import ServiceBridge

        bridge = asyncio.create_task(ServiceBridge(service, service.config.bus).run())
    await service.started.wait()
    if on_started is not None:
        on_started()
    interrupts = 0

    def interrupt() -> None:
        nonlocal interrupts
        interrupts += 1
        if interrupts == 1:
            print("interrupt: landing everyone (Ctrl-C again to stop now)", file=sys.stderr)
            service.operator("land")
        else:
            task.cancel()

    with contextlib.suppress(NotImplementedError):
        loop.add_signal_handler(signal.SIGINT, interrupt)
    reading = sys.stdin is not None and sys.stdin.isatty()
    if reading:
        loop.add_reader(sys.stdin, lambda: _stdin_line(service))
    try:
        return await task
    finally:
        if bridge is not None:
            bridge.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await bridge
        if reading:
            loop.remove_reader(sys.stdin)
        with contextlib.suppress(NotImplementedError):
            loop.remove_signal_handler(signal.SIGINT)
        if live is not None:
            live.stop()


def _stdin_line(service: MissionService) -> None:
    line = sys.stdin.readline()
    if line.strip():
        print(service.operator(line), file=sys.stderr)


def options(out: Path, speedup: float, control_port: int | None) -> ServiceOptions:
    return ServiceOptions(out_dir=out, speedup=speedup, control_port=control_port)
