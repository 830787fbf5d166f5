"""Fly the paper's experiment live: an embedded 5-vehicle sim_vehicle swarm and the service.

Takeoff, staging, coverage to convergence and landing over real loopback MAVLink (TCP, free
ports), with scenarios/paper-live.toml (10 m per domain unit) or ``--scenario FILE``. Writes the
run folder and its figures, and prints where they are. ``--signed`` signs every link with a new
key (the run folder's signing.key, mode 0600): the emulated vehicles start with it and trust no
link.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from groundstation.commands.run import add_forward_arguments, add_web_argument
from groundstation.commands.simulate import _positive

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "paper-live.toml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out", type=Path, default=Path("runs/demo"), metavar="DIR", help="(default runs/demo)"
    )
    parser.add_argument("--flavour", choices=("ardupilot", "px4"), default="ardupilot")
    parser.add_argument(
        "--speedup",
        type=_positive,
        default=2.0,
        metavar="X",
        help="emulator and mission clocks against wall time (default 2)",
    )
    parser.add_argument("--seed", type=int, default=0, help="emulator seed (default 0)")
    parser.add_argument("--no-table", action="store_true", help="no live table")
    parser.add_argument(
        "--signed", action="store_true", help="MAVLink 2 signing on every link, required"
    )
    add_web_argument(parser)
    add_forward_arguments(parser)
    parser.add_argument(
        "--scenario",
        type=Path,
        default=SCENARIO,
        metavar="FILE",
        help="a scenario with a [mission], one emulated vehicle per entry of its vehicles "
        "(default scenarios/paper-live.toml; e.g. scenarios/hillside-search.toml, a polygon "
        "search area with a keep-out zone)",
    )


def run(args: argparse.Namespace) -> int:
    import asyncio
    import dataclasses
    import logging

    from groundstation.config.live import load_live
    from groundstation.console.live import with_console
    from groundstation.console.start import web_config
    from groundstation.live.figures import plot_run
    from groundstation.live.foreground import options, run_foreground
    from groundstation.live.service import MissionService
    from groundstation.live.supervisor import SwarmPhase
    from protocols.mavlink.link import Endpoint
    from sim_vehicle.config import SwarmConfig
    from sim_vehicle.server import Swarm

    scenario, mission, safety = load_live(args.scenario)
    web = web_config(args.web, mission.web)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    signing = _demo_signing(args.out) if args.signed else None
    if signing is not None:
        mission = dataclasses.replace(mission, signing=signing)
    swarm_config = SwarmConfig(
        count=mission.count,
        flavour=args.flavour,
        origin=mission.origin,
        tcp_base=0,
        speedup=args.speedup,
        seed=args.seed,
        signing_key=signing.load_key() if signing is not None else None,
        trusted_link="none" if signing is not None else "tcp",
    )

    async def main():
        async with Swarm(swarm_config) as swarm:
            endpoints = [Endpoint("tcp", *swarm.endpoints(i).tcp) for i in range(mission.count)]
            service = MissionService(
                scenario, mission, safety,
                options(args.out, args.speedup, None, tuple(args.forward), args.forward_commands),
                endpoints=endpoints,
            )  # fmt: skip
            flight = run_foreground(service, table=not args.no_table)
            supervisor = await with_console(service, web, flight)
            return service, supervisor

    service, supervisor = asyncio.run(main())
    for t, text in service.events:
        if "converged" in text or "ABORTED" in text or "phase" in text:
            print(f"t={t:6.1f} s  {text}")
    if supervisor.phase is not SwarmPhase.DONE:
        print(f"error: the mission ended {supervisor.phase.value}; see {args.out / 'events.log'}")
        return 1
    coverage_png, metrics_png = plot_run(args.out)
    print(f"run folder: {args.out}")
    print(f"figures: {coverage_png} {metrics_png}")
    return 0


def _demo_signing(out: Path):
    """The demo's key: the run folder's signing.key, made on the first signed demo."""
    import secrets

    from groundstation.config.signing import SigningConfig
    from protocols.mavlink.signing import timestamp_path, write_key

    key_file = out / "signing.key"
    if not key_file.exists():
        out.mkdir(parents=True, exist_ok=True)
        write_key(key_file, secrets.token_bytes(32))
    return SigningConfig(key_file, None, True, timestamp_path(key_file), "--signed")
