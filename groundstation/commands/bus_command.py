"""Send an operator command to a mission over the bus and print every answer.

COMMAND is start, pause, resume, land, rtl, status or density; --sysid N addresses one vehicle
(`land` then lands it alone and the others re-cover its area); `density --file FILE` replaces
the density in flight (FILE as each receiver finds it on its own machine). Every agent, or the
central service, answers for itself, one JSON line each. Exit status 0 if the central service
answered, or --expect agents did (default: the mission's vehicle count, 1 with --sysid), within
--timeout; 1 otherwise.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from groundstation.commands.simulate import _positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from protocols.bus.keys import COMMANDS

    parser.add_argument("scenario", type=Path, metavar="MISSION.toml")
    parser.add_argument("command", choices=COMMANDS)
    parser.add_argument("--sysid", type=int, metavar="N", help="only this vehicle")
    parser.add_argument("--file", metavar="FILE", help="density: the new density's file")
    parser.add_argument("--mode", choices=("peer", "client"), help="override [mission.bus] mode")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT")
    parser.add_argument("--no-multicast", action="store_true")
    parser.add_argument("--tls-certificate", type=Path, metavar="PEM", help="this session's own")
    parser.add_argument("--tls-key", type=Path, metavar="PEM", help="(with [mission.bus.tls])")
    parser.add_argument("--expect", type=int, metavar="N", help="agents that must answer")
    parser.add_argument("--timeout", type=_positive, default=5.0, metavar="S", help="(default 5)")


def run(args: argparse.Namespace) -> int:
    import json

    from groundstation.config.keyspace import mission_name
    from groundstation.config.live import load_live
    from protocols.bus.config import for_tool, with_identity
    from protocols.bus.query import answered, send_command
    from protocols.tables import ConfigError

    scenario, mission, _ = load_live(args.scenario)
    bus = for_tool(
        mission.bus, mode=args.mode, connect=args.connect or (), multicast=not args.no_multicast
    )
    bus = with_identity(bus, args.tls_certificate, args.tls_key)
    if (args.command == "density") != (args.file is not None):
        raise ConfigError("--file", "goes with density, and density needs it")
    body = {"sysid": args.sysid} if args.sysid is not None else None
    if args.file is not None:
        body = {**(body or {}), "file": args.file}
    expect = args.expect or (1 if args.sysid is not None else mission.count)
    name = mission_name(scenario, bus)
    answers = send_command(bus, name, args.command, body, args.timeout, expect)
    for answer in answers:
        print(json.dumps(answer))
    return 0 if answered(answers, expect) else 1
