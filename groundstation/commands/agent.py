"""Fly one vehicle of a mission as a decentralised agent: MAVLink to it, Zenoh to the team.

One process per vehicle (as on a companion computer). The agent links to its vehicle over
MAVLink, publishes its state on the bus (`[mission.bus]`; without one, Zenoh's embedded peer
mode), hears its neighbours' states, computes its own velocity (coverage from the neighbours
whose disks overlap its own, then the decentralised filter of eq. 13) and sends it. The team's
phases (start, takeoff, staging, coverage, landing) are agreed through the bus; operator commands
reach every agent through the mission's command queryable (`groundstation bus-command`).
The robot is the position of --vehicle in [mission] vehicles unless --robot says otherwise.
Ctrl-C (or SIGTERM) lands this vehicle; a second one stops at once. Exit status 0 once the vehicle
has landed, 1 if it failed.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from groundstation.commands.simulate import _positive


def _probability(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text!r}")
    return value


def _seconds(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and 0.0 <= value <= 60.0):
        raise argparse.ArgumentTypeError(f"must be in [0, 60] s, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", type=Path, metavar="MISSION.toml")
    parser.add_argument(
        "--vehicle", required=True, metavar="CONNECTION", help="tcp:HOST:PORT, udpin:… or udpout:…"
    )
    parser.add_argument("--robot", type=int, metavar="K", help="robot index in [[robots]]")
    parser.add_argument("--sysid", type=int, metavar="N", help="the vehicle's system id")
    parser.add_argument(
        "--speedup",
        type=_positive,
        default=1.0,
        metavar="X",
        help="mission clock rate against wall time: only with an emulator run as fast (default 1)",
    )
    bus = parser.add_argument_group("bus (override [mission.bus])")
    bus.add_argument("--mode", choices=("peer", "client", "router"))
    bus.add_argument("--listen", action="append", metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7447")
    bus.add_argument("--connect", action="append", metavar="ENDPOINT")
    bus.add_argument("--no-multicast", action="store_true", help="no multicast scouting")
    bus.add_argument("--tls-certificate", type=Path, metavar="PEM", help="this agent's own")
    bus.add_argument("--tls-key", type=Path, metavar="PEM", help="(with [mission.bus.tls])")
    parser.add_argument("--out", type=Path, metavar="DIR", help="write a run folder here")
    parser.add_argument("-v", "--verbose", action="store_true", help="log every event")
    faults = parser.add_argument_group("fault injection on received states (tests)")
    faults.add_argument("--bus-loss", type=_probability, default=0.0, metavar="P")
    faults.add_argument("--bus-delay", type=_seconds, default=0.0, metavar="S")
    faults.add_argument("--bus-jitter", type=_seconds, default=0.0, metavar="S")
    faults.add_argument("--fault-seed", type=int, default=0, metavar="N")


def run(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses
    import logging
    import sys

    from groundstation.agent.runtime import Agent, AgentOptions
    from groundstation.config.live import load_live
    from groundstation.vehicles.signals import stop_signals
    from protocols.bus.config import BusConfig, check_endpoint, with_identity
    from protocols.link_faults import LinkFaults
    from protocols.mavlink.link import Endpoint
    from protocols.tables import ConfigError

    scenario, mission, safety = load_live(args.scenario)
    try:
        endpoint = Endpoint.parse(args.vehicle)
    except ValueError as err:
        raise ConfigError("--vehicle", str(err)) from None
    robot = args.robot
    if robot is None:
        if args.vehicle not in mission.vehicles:
            raise ConfigError(
                "--vehicle", f"{args.vehicle} is not in [mission] vehicles: give --robot"
            )
        robot = mission.vehicles.index(args.vehicle)
    if not 0 <= robot < len(scenario.positions):
        raise ConfigError("--robot", f"must be in 0..{len(scenario.positions) - 1}, got {robot}")
    bus = mission.bus or BusConfig()
    changes: dict = {}
    if args.mode:
        changes["mode"] = args.mode
    for name in ("listen", "connect"):
        values = getattr(args, name)
        if values:
            tls = bus.tls is not None
            changes[name] = tuple(check_endpoint(v, f"--{name}", tls=tls) for v in values)
    if args.no_multicast:
        changes["multicast"] = False
    bus = with_identity(dataclasses.replace(bus, **changes), args.tls_certificate, args.tls_key)
    faults = LinkFaults(args.bus_loss, args.bus_delay, args.bus_jitter)
    options = AgentOptions(
        speedup=args.speedup,
        sysid=args.sysid,
        faults=faults,
        fault_seed=args.fault_seed,
        out_dir=args.out,
    )
    level = logging.INFO if args.verbose else logging.WARNING
    logging.basicConfig(level=level, format="%(message)s", stream=sys.stderr)
    if faults.active:
        print(f"fault injection on received states: {faults}, seed {args.fault_seed}",
              file=sys.stderr)  # fmt: skip
    agent = Agent(scenario, mission, safety, endpoint, robot, bus, options)

    async def main() -> int:
        task = asyncio.create_task(agent.run())

        def land(name: str) -> None:
            if agent.started.is_set():
                agent.event(agent.clock.now(), f"{name}: landing")
                agent.land_now()
            else:
                task.cancel()

        def stop(name: str) -> None:
            if agent.started.is_set():
                agent.event(agent.clock.now(), f"{name} again: stopping now")
            task.cancel()

        with stop_signals(land, stop):
            try:
                return await task
            except asyncio.CancelledError:
                return 1

    status = asyncio.run(main())
    for t, text in agent.events[-3:]:
        print(f"t={t:.1f} {text}", file=sys.stderr)
    return status
