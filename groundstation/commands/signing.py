"""MAVLink 2 signing keys: make one, install it on vehicles, or turn signing off.

    groundstation signing keygen FILE                     a new random key, mode 0600
    groundstation signing setup --key FILE CONNECTION...  SETUP_SIGNING to each vehicle, then
                                                          check that it signs what it sends
    groundstation signing disable CONNECTION...           the all-zero key: signing off

Set up over a link the vehicle trusts: ArduPilot accepts unsigned frames only on channel 0 (USB
on a board, SERIAL0 in SITL, tcp:HOST:5760+10·i) once it has a key. An armed vehicle refuses
(ArduPilot: "ERROR: Won't setup signing when armed"). `disable --key FILE` signs the request,
for a vehicle reached over a link it does not trust. Exit status 0 when every vehicle confirmed,
1 otherwise, one line per vehicle.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from groundstation.commands.simulate import _positive


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    keygen = sub.add_parser("keygen", help="write a new random key (64 hex digits, mode 0600)")
    keygen.add_argument("file", type=Path, metavar="FILE")
    for name, text in (("setup", "install the key on each vehicle"),
                       ("disable", "turn signing off on each vehicle")):  # fmt: skip
        action = sub.add_parser(name, help=text)
        action.add_argument("--key", type=Path, required=name == "setup", metavar="FILE")
        action.add_argument("connections", nargs="+", metavar="CONNECTION",
                            help="tcp:HOST:PORT, udpout:HOST:PORT or udpin:HOST:PORT")  # fmt: skip
        action.add_argument("--timeout", type=_positive, default=10.0, metavar="S",
                            help="per vehicle (default 10)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    import asyncio
    import secrets

    from protocols.mavlink.link import Endpoint
    from protocols.mavlink.signing import SigningKeyError, key_id, read_key, write_key
    from protocols.tables import ConfigError

    if args.action == "keygen":
        try:
            write_key(args.file, secrets.token_bytes(32))
        except FileExistsError:
            raise ConfigError(str(args.file), "exists: a key is never overwritten") from None
        print(f"key {key_id(read_key(args.file))} written to {args.file} (mode 0600)")
        return 0
    key = None
    if args.key is not None:
        try:
            key = read_key(args.key)
        except SigningKeyError as err:
            raise ConfigError("--key", str(err)) from None
    endpoints = []
    for text in args.connections:
        try:
            endpoints.append(Endpoint.parse(text))
        except ValueError as err:
            raise ConfigError(text, str(err)) from None
    from groundstation.vehicles.provisioning import provision

    results = asyncio.run(provision(endpoints, key, args.action == "setup", args.timeout))
    for _ok, line in results:
        print(line)
    return 0 if all(ok for ok, _ in results) else 1
