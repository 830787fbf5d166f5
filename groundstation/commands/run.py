"""Fly a scenario's [mission] on real MAVLink links (vehicles, SITL or sim-vehicle).

Writes the run folder (telemetry.tlog, states.csv, setpoints.csv, metrics.csv, events.log,
scenario.toml) and shows a live table on a terminal. Operator commands, one per line on stdin or
on the control socket (--control-port): start, pause, resume, land, rtl, land N, status.
Ctrl-C or SIGTERM lands everyone; a second one stops at once. Exit status 0 if the mission ended
(done), 1 if it was aborted or stopped.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from groundstation.commands.simulate import _positive


def forward_endpoint(text: str):
    """--forward: a udpout:HOST:PORT endpoint (argparse type)."""
    from protocols.mavlink.link import Endpoint

    try:
        endpoint = Endpoint.parse(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"{text!r}: {err}") from None
    if endpoint.kind != "udpout":
        raise argparse.ArgumentTypeError(f"{text!r}: must be udpout:HOST:PORT")
    return endpoint


def add_forward_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--forward",
        type=forward_endpoint,
        action="append",
        default=[],
        metavar="udpout:HOST:PORT",
        help="mirror every vehicle's MAVLink traffic there (QGroundControl, MAVProxy); "
        "repeatable. Read-only: what they send is dropped",
    )
    parser.add_argument(
        "--forward-commands",
        action="store_true",
        help="relay what the --forward peers send to its target vehicle (never their "
        "setpoints to a vehicle under control)",
    )


def add_web_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--web",
        metavar="[HOST:]PORT",
        help="the operator console in a browser on HOST:PORT (HOST 127.0.0.1 unless given, "
        "PORT 0: any free one); its URL, with the access token, is printed. Also [mission.web]",
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, metavar="MISSION.toml")
    parser.add_argument(
        "--out", type=Path, metavar="DIR", help="run folder (default runs/<scenario name>-live)"
    )
    parser.add_argument(
        "--control-port",
        type=int,
        metavar="PORT",
        help="operator commands over TCP on 127.0.0.1:PORT (0: any free port, printed)",
    )
    parser.add_argument("--no-table", action="store_true", help="no live table")
    add_web_argument(parser)
    add_forward_arguments(parser)
    parser.add_argument(
        "--speedup",
        type=_positive,
        default=1.0,
        metavar="X",
        help="mission clock rate against wall time: only for an emulator run with the same "
        "--speedup (default 1)",
    )


def run(args: argparse.Namespace) -> int:
    import asyncio
    import logging

    from groundstation.config.live import load_live
    from groundstation.console.live import with_console
    from groundstation.console.start import web_config
    from groundstation.live.foreground import options, run_foreground
    from groundstation.live.service import MissionService
    from groundstation.live.supervisor import SwarmPhase

    scenario, mission, safety = load_live(args.scenario)
    web = web_config(args.web, mission.web)
    out = args.out if args.out is not None else Path("runs") / f"{scenario.path.stem}-live"
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    service = MissionService(
        scenario, mission, safety,
        options(out, args.speedup, args.control_port, tuple(args.forward), args.forward_commands),
    )  # fmt: skip

    def announce() -> None:
        if service.control_address is not None:
            host, port = service.control_address
            print(f"operator commands: nc {host} {port}", flush=True)

    supervisor = asyncio.run(
        with_console(service, web, run_foreground(service, table=not args.no_table,
                                                  on_started=announce))
    )  # fmt: skip
    for t, text in service.events[-5:]:
        print(f"t={t:.1f} {text}")
    print(f"{out}: {supervisor.phase.value}; events in {out / 'events.log'}")
    return 0 if supervisor.phase is SwarmPhase.DONE else 1
