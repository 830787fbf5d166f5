"""Routing by (system id, component id), with duplicate-id detection by source.

A (sysid, compid) is bound to the first source it is heard from (a UDP address or a stream
connection, any hashable key). Another source claiming the same id while the bound one is alive
(heard within ``rebind_after_s``) is a duplicate or a spoof: its messages are dropped, counted and
reported once per (id, source) as a :class:`RouteEvent`; they never reach the vehicle's state. If
the bound source stays silent longer than that, the id moves to the new source (a reconnect, a
new address after a reboot), which is reported too.

Sans-I/O: time is an argument; the table of routes is bounded like the transports' peer tables.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

from .codec import MAVLinkMessage, PeerTable

Source = TypeVar("Source")
Address = tuple[int, int]


class RouteEventKind(enum.Enum):
    NEW = "new"
    MOVED = "moved"
    DUPLICATE = "duplicate"


@dataclass(frozen=True)
class RouteEvent:
    kind: RouteEventKind
    address: Address
    source: Any
    previous: Any = None
    at: float = 0.0

    def describe(self) -> str:
        sysid, compid = self.address
        if self.kind is RouteEventKind.NEW:
            return f"system {sysid}/{compid} found at {self.source}"
        if self.kind is RouteEventKind.MOVED:
            return f"system {sysid}/{compid} moved from {self.previous} to {self.source}"
        return (
            f"duplicate system id {sysid}/{compid} from {self.source} "
            f"(bound to {self.previous}): ignored"
        )


@dataclass(slots=True)
class Route(Generic[Source]):
    source: Source
    last_seen: float
    frames: int = 0


class Router(Generic[Source]):
    """Binds MAVLink addresses to sources and filters what each source may speak for."""

    def __init__(self, *, rebind_after_s: float = 5.0, max_routes: int = 4096) -> None:
        self.rebind_after_s = rebind_after_s
        self._routes: dict[Address, Route[Source]] = {}
        self.max_routes = max_routes
        # Duplicates already reported: a spoofer at 10 Hz is logged once, not ten times a second.
        self._reported: PeerTable[tuple[Address, Any], bool] = PeerTable(
            lambda _key: True, max_peers=1024, idle_timeout_s=60.0
        )
        self.events: list[RouteEvent] = []
        self.duplicates = 0
        self.dropped_no_room = 0

    def accept(self, source: Source, msg: MAVLinkMessage, now: float) -> bool:
        """True if ``msg`` from ``source`` may be used; False for a duplicate id (dropped)."""
        header = msg.get_header()
        address = (header.srcSystem, header.srcComponent)
        route = self._routes.get(address)
        if route is None:
            if len(self._routes) >= self.max_routes:
                self.dropped_no_room += 1
                return False
            self._routes[address] = Route(source, now, 1)
            self.events.append(RouteEvent(RouteEventKind.NEW, address, source, at=now))
            return True
        if route.source == source:
            route.last_seen = now
            route.frames += 1
            return True
        if now - route.last_seen <= self.rebind_after_s:
            self.duplicates += 1
            key = (address, source)
            if key not in self._reported:
                self.events.append(
                    RouteEvent(RouteEventKind.DUPLICATE, address, source, route.source, now)
                )
            self._reported.touch(key, now)
            self._reported.expire(now)
            return False
        self.events.append(RouteEvent(RouteEventKind.MOVED, address, source, route.source, now))
        self._routes[address] = Route(source, now, 1)
        return True

    def source_of(self, sysid: int, compid: int = 1) -> Source | None:
        route = self._routes.get((sysid, compid))
        return None if route is None else route.source

    def forget_source(self, source: Source) -> list[Address]:
        """Drop every route through ``source`` (a closed connection); returns their addresses."""
        gone = [a for a, r in self._routes.items() if r.source == source]
        for address in gone:
            del self._routes[address]
        return gone

    def drain_events(self) -> list[RouteEvent]:
        events, self.events = self.events, []
        return events

    def __len__(self) -> int:
        return len(self._routes)
