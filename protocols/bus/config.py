"""The `[mission.bus]` table: how a process joins the Zenoh bus, and the mission's key space.

    [mission.bus]
    mode = "peer"            # "peer" (default), "client" (of a router) or "router"
    listen = ["tcp/127.0.0.1:7447"]    # endpoints to accept sessions on (default: Zenoh's)
    connect = ["tcp/127.0.0.1:7448"]   # endpoints to connect to (a router, or other peers)
    multicast = true         # multicast scouting: peers on one LAN find each other unaided
    name = "paper-live"      # the <mission> key chunk (default: the scenario file's stem)
    cell_m = 40.0            # side of a spatial cell, metres (default: the neighbour reach)

Three ways to run (see `session` and the README):
- embedded (nothing configured): peer mode with multicast scouting; on one machine (or one LAN)
  every process finds the others, no server;
- peers with explicit endpoints (`multicast = false`, `listen`/`connect`): no multicast needed,
  e.g. on loopback or across routed networks;
- client of a router (`mode = "client"`, `connect` = the router): every session talks only to the
  router (`groundstation bus-router` or any `zenohd`), which forwards by subscription.

Every process of one mission needs the same `name` and `cell_m`; endpoints may differ per process
(`groundstation agent --listen/--connect` override them).
This module does not import Zenoh, so reading a scenario stays cheap.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Sequence
from dataclasses import dataclass

from protocols.tables import ConfigError, Table

from .keys import check_mission

MODES = ("peer", "client", "router")
_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic|ws|unixsock-stream)/\S+$")


@dataclass(frozen=True)
class BusConfig:
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast: bool = True
    #: The mission's key chunk; None: the scenario file's stem.
    name: str | None = None
    #: Spatial cell side in metres; None: derived from the scenario (the neighbour reach).
    cell_m: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("mission.bus.mode", f"must be one of {', '.join(MODES)}")
        for field, endpoints in (("listen", self.listen), ("connect", self.connect)):
            for v in endpoints:
                check_endpoint(v, f"mission.bus.{field}")
        if self.mode == "client" and not self.connect:
            raise ConfigError(
                "mission.bus.connect", "client mode needs the router endpoint(s) to connect to"
            )


def for_tool(
    bus: BusConfig | None,
    *,
    mode: str | None = None,
    connect: Sequence[str] = (),
    multicast: bool = True,
) -> BusConfig:
    """The bus of a command-line tool (`bus-command`, `view --bus`): it never listens, it is a
    peer (or client) that connects; ``mode``, ``connect`` and ``multicast`` override the file."""
    bus = bus or BusConfig()
    changes: dict = {"listen": ()}
    if mode:
        changes["mode"] = mode
    elif bus.mode == "router":
        changes["mode"] = "peer"
    if connect:
        changes["connect"] = tuple(check_endpoint(v, "--connect") for v in connect)
    if not multicast:
        changes["multicast"] = False
    return dataclasses.replace(bus, **changes)


def check_endpoint(text: str, field: str) -> str:
    if not isinstance(text, str) or not _ENDPOINT.match(text):
        raise ConfigError(field, f"{text!r} is not an endpoint like 'tcp/127.0.0.1:7447'")
    return text


def parse_bus(t: Table) -> BusConfig:
    """The `[mission.bus]` table; all keys optional."""
    mode = t.string("mode", "peer", choices=MODES)
    endpoints = {}
    for key in ("listen", "connect"):
        value = t.raw(key, [])
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise ConfigError(t.field(key), "must be an array of endpoint strings")
        endpoints[key] = tuple(check_endpoint(v, t.field(key)) for v in value)
    multicast = t.boolean("multicast", True)
    name = t.raw("name", None)
    if name is not None:
        if not isinstance(name, str):
            raise ConfigError(t.field("name"), "must be a string")
        try:
            check_mission(name)
        except ValueError as err:
            raise ConfigError(t.field("name"), str(err)) from None
    cell_m = t.number("cell_m", gt=0.0) if t.has("cell_m") else None
    t.finish()
    if mode == "client" and not endpoints["connect"]:
        raise ConfigError(
            t.field("connect"), "client mode needs the router endpoint(s) to connect to"
        )
    return BusConfig(mode, endpoints["listen"], endpoints["connect"], multicast, name, cell_m)
