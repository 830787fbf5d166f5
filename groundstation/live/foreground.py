"""Running the service in the foreground: what `run` and `demo` share.

Operator input: each line typed on a terminal (or sent to the control socket) is one command:
``start``, ``pause``, ``resume``, ``land``, ``rtl``, ``land N``, ``status``. A first Ctrl-C or
SIGTERM lands everyone and waits for them, logged; a second stops the service at once (vehicles
then follow their own failsafes), also logged (`vehicles.signals`).
"""

from __future__ import annotations

import asyncio
import contextlib
import sys
from collections.abc import Callable
from pathlib import Path

from groundstation.live.service import MissionService, ServiceOptions
from groundstation.live.supervisor import Supervisor
from groundstation.vehicles.signals import stop_signals
from protocols.mavlink.link import Endpoint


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
        from groundstation.live.bus_bridge import ServiceBridge

        bridge = asyncio.create_task(ServiceBridge(service, service.config.bus).run())
    await service.started.wait()
    if on_started is not None:
        on_started()

    def land(name: str) -> None:
        service.event(service.clock.now(), f"{name}: landing everyone")
        service.operator("land")

    def stop(name: str) -> None:
        service.event(service.clock.now(), f"{name} again: stopping now")
        task.cancel()

    reading = sys.stdin is not None and sys.stdin.isatty()
    if reading:
        loop.add_reader(sys.stdin, lambda: _stdin_line(service))
    try:
        with stop_signals(land, stop):
            try:
                return await task
            except asyncio.CancelledError:
                if not task.cancelled():
                    raise
                return service.supervisor
    finally:
        if bridge is not None:
            bridge.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await bridge
        if reading:
            loop.remove_reader(sys.stdin)
        if live is not None:
            live.stop()


def _stdin_line(service: MissionService) -> None:
    line = sys.stdin.readline()
    if line.strip():
        print(service.operator(line), file=sys.stderr)


def options(
    out: Path,
    speedup: float,
    control_port: int | None,
    forward: tuple[Endpoint, ...] = (),
    forward_commands: bool = False,
) -> ServiceOptions:
    return ServiceOptions(out_dir=out, speedup=speedup, control_port=control_port,
                          forward=forward, forward_commands=forward_commands)  # fmt: skip
