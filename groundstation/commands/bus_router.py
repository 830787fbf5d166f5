"""Run a Zenoh router for the bus, for agents and services in client mode (no zenohd needed).

Clients (`[mission.bus] mode = "client"`, `connect = ["tcp/HOST:PORT"]`) talk only to the router,
which forwards each sample to the sessions subscribed to it. Prints the endpoints it listens on,
then runs until Ctrl-C or SIGTERM. --mission MISSION.toml takes the guarded bus of that file
([mission.bus.tls] and [mission.bus.acl]): the router then speaks mutual TLS only (default
endpoint tls/0.0.0.0:7447) and drops the writes of non-publishers before it forwards them.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="where to accept sessions (repeatable; default tcp/0.0.0.0:7447, tls/… with TLS)",
    )
    parser.add_argument(
        "--multicast", action="store_true", help="also answer multicast scouting (off by default)"
    )
    parser.add_argument(
        "--mission", type=Path, metavar="MISSION.toml", help="TLS and ACL of its [mission.bus]"
    )
    parser.add_argument("--tls-certificate", type=Path, metavar="PEM", help="the router's own")
    parser.add_argument("--tls-key", type=Path, metavar="PEM")


def run(args: argparse.Namespace) -> int:
    import signal
    import sys
    import threading

    from protocols.bus.config import BusConfig, check_endpoint, with_identity
    from protocols.bus.session import open_session
    from protocols.tables import ConfigError

    guarded = BusConfig()
    if args.mission is not None:
        from groundstation.config.live import load_live

        guarded = load_live(args.mission)[1].bus or BusConfig()
    elif args.tls_certificate or args.tls_key:
        raise ConfigError("--tls-certificate", "needs --mission (its [mission.bus.tls])")
    guarded = with_identity(guarded, args.tls_certificate, args.tls_key)
    tls = guarded.tls is not None
    default = "tls/0.0.0.0:7447" if tls else "tcp/0.0.0.0:7447"
    listen = tuple(check_endpoint(e, "--listen", tls=tls) for e in (args.listen or [default]))
    bus = BusConfig(
        mode="router", listen=listen, multicast=args.multicast, name=guarded.name,
        tls=guarded.tls, acl=guarded.acl,
    )  # fmt: skip
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda _sig, _frame: stop.set())
    session = open_session(bus)
    try:
        guard = " (mutual TLS)" if tls else ""
        if bus.acl is not None:
            guard = f" (mutual TLS, ACL on swarm/{bus.name}/: {', '.join(bus.acl.publishers)})"
        print(f"bus router {session.info.zid()} listening on {', '.join(listen)}{guard}",
              flush=True)  # fmt: skip
        stop.wait()
    finally:
        session.close()
    print("bus router stopped", file=sys.stderr)
    return 0
