"""Watch a swarm in the browser console without flying it: a recorded run, or the agents' bus.

    groundstation view RUN_DIR                 replay a run folder of `groundstation run`/`demo`
    groundstation view --bus MISSION.toml      the agents' states on the Zenoh bus, live

The replay reads states.csv, metrics.csv, events.log and scenario.toml, and has play, pause,
seek and speed on the page; a folder that lacks one of them is refused with one line naming the
file. The URL (with its access token) is printed; Ctrl-C stops.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from groundstation.commands.run import add_web_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, nargs="?", metavar="RUN_DIR")
    parser.add_argument("--bus", type=Path, metavar="MISSION.toml", help="the agents' bus")
    parser.add_argument("--mode", choices=("peer", "client"), help="override [mission.bus] mode")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT")
    parser.add_argument("--no-multicast", action="store_true")
    parser.add_argument("--tls-certificate", type=Path, metavar="PEM", help="this session's own")
    parser.add_argument("--tls-key", type=Path, metavar="PEM", help="(with [mission.bus.tls])")
    add_web_argument(parser)


def run(args: argparse.Namespace) -> int:
    import asyncio
    import contextlib

    from groundstation.console.start import start_console, web_config
    from protocols.tables import ConfigError

    if (args.run_dir is None) == (args.bus is None):
        raise ConfigError("view", "give a RUN_DIR or --bus MISSION.toml (one of them)")
    if args.bus is not None:
        from groundstation.config.live import load_live
        from groundstation.console.bus import BusSource
        from protocols.bus.config import for_tool, with_identity

        scenario, mission, safety = load_live(args.bus)
        bus = for_tool(
            mission.bus, mode=args.mode, connect=args.connect or (), multicast=not args.no_multicast
        )
        bus = with_identity(bus, args.tls_certificate, args.tls_key)
        source = BusSource(scenario, mission, safety, bus)
        configured = mission.web
    else:
        from groundstation.console.replay import ReplaySource

        source = ReplaySource(args.run_dir)
        configured = source.scenario.mission.web if source.scenario.mission else None
    web = web_config(args.web if args.web is not None else None, configured)
    if web is None:
        web = web_config("127.0.0.1:8080", None)

    async def serve() -> None:
        if args.bus is not None:
            await source.open()
        server = await start_console(source, web)
        try:
            await asyncio.Event().wait()
        finally:
            await server.close()
            if args.bus is not None:
                await source.close()

    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(serve())
    return 0
