"""Zenoh session configuration for the bus: peer, client-of-a-router, or router.

- peer (the default): sessions find each other by multicast scouting on the local network, so on
  one machine nothing else needs to run; `listen`/`connect` add explicit endpoints, and
  `multicast = false` restricts a session to them (as the tests do, on loopback).
- client: every session connects to the Zenoh router(s) in `connect` (e.g. a `zenohd`, or
  `groundstation bus-router`), which relays all traffic; no multicast needed.
- router: this session is itself a router that clients and peers can connect to.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import zenoh

from groundstation.configtable import ConfigError, Table

MODES = ("peer", "client", "router")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


@dataclass(frozen=True)
class BusConfig:
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast: bool = True

    def zenoh_config(self) -> zenoh.Config:
        config = zenoh.Config()
        config.insert_json5("mode", json.dumps(self.mode))
        if self.listen:
            config.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            config.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        config.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast))
        return config


def parse_bus(t: Table) -> BusConfig:
    """The `[mission.bus]` table; all keys optional."""
    mode = t.string("mode", "peer", choices=MODES)
    endpoints = {}
    for key in ("listen", "connect"):
        value = t.raw(key, [])
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(t.field(key), "must be an array of endpoint strings")
        for v in value:
            if not _ENDPOINT.match(v):
                raise ConfigError(
                    t.field(key), f"{v!r} is not an endpoint like 'tcp/127.0.0.1:7447'"
                )
        endpoints[key] = tuple(value)
    multicast = t.boolean("multicast", True)
    t.finish()
    if mode == "client" and not endpoints["connect"]:
        raise ConfigError(
            t.field("connect"), "client mode needs the router endpoint(s) to connect to"
        )
    return BusConfig(mode, endpoints["listen"], endpoints["connect"], multicast)


def open_session(config: BusConfig) -> zenoh.Session:
    return zenoh.open(config.zenoh_config())
