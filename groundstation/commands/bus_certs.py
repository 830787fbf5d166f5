"""Make the certificates of a guarded bus: a CA, and a certificate and key per name (CN = name).

Writes OUT_DIR/ca.pem and ca.key (once: an existing CA signs the new names), then NAME.pem and
NAME.key for every --names entry; keys are written with mode 0600, never overwritten. Each
certificate names NAME, its own hosts (NAME=HOST,HOST) and every --host (default localhost,
127.0.0.1, ::1): a session connecting to tls/HOST:PORT checks that the listener's certificate
names HOST. Point [mission.bus.tls] at the CA and at each process's certificate and key, and list
the names allowed to write in [mission.bus.acl] publishers (docs/decentralised.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def _identity(text: str):
    from protocols.bus.certs import Identity

    try:
        return Identity.parse(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("out_dir", type=Path, metavar="OUT_DIR")
    parser.add_argument(
        "--names", nargs="+", required=True, type=_identity, metavar="NAME[=HOST,...]",
        help="one certificate each, e.g. gs agent-1=10.0.0.11 agent-2=10.0.0.12",
    )  # fmt: skip
    parser.add_argument(
        "--host", action="append", metavar="HOST",
        help="a DNS name or address in every certificate (repeatable; default the loopback)",
    )  # fmt: skip
    parser.add_argument(
        "--days", type=int, default=365, metavar="N", help="certificate validity (default 365)"
    )


def run(args: argparse.Namespace) -> int:
    from protocols.bus.certs import LOOPBACK_HOSTS, make_certificates
    from protocols.tables import ConfigError

    if args.days < 1:
        raise ConfigError("--days", f"must be ≥ 1, got {args.days}")
    hosts = tuple(args.host) if args.host else LOOPBACK_HOSTS
    try:
        written = make_certificates(args.out_dir, args.names, hosts, args.days)
    except FileExistsError as err:
        raise ConfigError("--names", str(err)) from None
    except ValueError as err:
        raise ConfigError("bus-certs", str(err)) from None
    for path in written:
        print(path)
    return 0
