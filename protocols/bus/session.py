"""Zenoh sessions for the bus: peer, client-of-a-router, or router (see `config`).

- peer (the default): sessions find each other by multicast scouting on the local network, so on
  one machine nothing else needs to run; `listen`/`connect` add explicit endpoints, and
  `multicast = false` restricts a session to them (as the tests do, on loopback). Peers that
  reach one another through explicit endpoints also learn of the others by gossip.
- client: every session connects to the Zenoh router(s) in `connect` (e.g. a `zenohd`, or
  `groundstation bus-router`), which relays all traffic; no multicast needed.
- router: this session is itself a router that clients and peers can connect to.

With `tls` (the guarded bus) the session speaks nothing but mutual TLS: Zenoh's link protocols
are limited to tls, both sides show a certificate of the mission's CA, and the session listens on
its `listen` endpoints only (none if empty: Zenoh's default tcp/[::]:0 would be an open door).
With `acl` it also applies `BusConfig.access_control` to everything it receives.
"""

from __future__ import annotations

import json

import zenoh

from .config import MODES, BusConfig, parse_bus

__all__ = ["MODES", "BusConfig", "open_session", "parse_bus", "zenoh_config"]


def zenoh_config(config: BusConfig) -> zenoh.Config:
    z = zenoh.Config()
    z.insert_json5("mode", json.dumps(config.mode))
    if config.listen:
        z.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
    if config.connect:
        z.insert_json5("connect/endpoints", json.dumps(list(config.connect)))
    z.insert_json5("scouting/multicast/enabled", json.dumps(config.multicast))
    if config.tls is not None:
        tls = config.tls
        z.insert_json5("transport/link/protocols", json.dumps(["tls"]))
        z.insert_json5("listen/endpoints", json.dumps(list(config.listen)))
        for key, value in (
            ("root_ca_certificate", str(tls.ca)),
            ("listen_certificate", str(tls.certificate)),
            ("listen_private_key", str(tls.key)),
            ("connect_certificate", str(tls.certificate)),
            ("connect_private_key", str(tls.key)),
            ("enable_mtls", True),
            ("verify_name_on_connect", tls.verify_name),
        ):
            z.insert_json5(f"transport/link/tls/{key}", json.dumps(value))
    acl = config.access_control()
    if acl is not None:
        z.insert_json5("access_control", json.dumps(acl))
    return z


def open_session(config: BusConfig) -> zenoh.Session:
    return zenoh.open(zenoh_config(config))
