"""Run a Zenoh router for the bus, for agents and services in client mode (no zenohd needed).

Clients (`[mission.bus] mode = "client"`, `connect = ["tcp/HOST:PORT"]`) talk only to the router,
which forwards each sample to the sessions subscribed to it. Prints the endpoints it listens on,
then runs until Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to accept sessions on (repeatable; default tcp/0.0.0.0:7447)",
    )
    parser.add_argument(
        "--multicast", action="store_true", help="also answer multicast scouting (off by default)"
    )


def run(args: argparse.Namespace) -> int:
    import signal
    import sys
    import threading

    from protocols.bus.config import BusConfig, check_endpoint
    from protocols.bus.session import open_session

    listen = tuple(check_endpoint(e, "--listen") for e in (args.listen or ["tcp/0.0.0.0:7447"]))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda _sig, _frame: stop.set())
    session = open_session(BusConfig(mode="router", listen=listen, multicast=args.multicast))
    try:
        print(f"bus router {session.info.zid()} listening on {', '.join(listen)}", flush=True)
        stop.wait()
    finally:
        session.close()
    print("bus router stopped", file=sys.stderr)
    return 0
