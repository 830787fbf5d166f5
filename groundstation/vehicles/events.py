"""Typed events the sans-I/O cores queue and their asyncio adapter drains in one place.

A core never calls back into its owner: it queues an event and the adapter
(`vehicles.adapter.LiveAdapter.drain_events`) takes it from there, as aioquic's
`QuicConnection.next_event` does. `protocols.mavlink.router.RouteEvent` is the router's own
event type; everything with a `describe()` line goes to the event log.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from groundstation.vehicles.fleet import VehicleState
    from protocols.mavlink.link import Link


@dataclass(frozen=True, slots=True)
class Notice:
    """A line for the operator and the event log."""

    text: str

    def describe(self) -> str:
        return self.text


@dataclass(frozen=True, slots=True)
class VehicleHeard:
    """A new vehicle (system id) sent its first message, on ``link``."""

    vehicle: VehicleState
    link: Link


@dataclass(slots=True)  # not frozen: one per position, and a frozen __init__ costs twice as much
class PositionIn:
    """An accepted position of ``sysid`` (the control tick locks its phase to these)."""

    sysid: int


class EventQueue:
    """The events one core has queued since its adapter last drained it."""

    __slots__ = ("_queue",)

    def __init__(self) -> None:
        self._queue: list = []

    def notice(self, text: str) -> None:
        self._queue.append(Notice(text))

    def push(self, event: object) -> None:
        self._queue.append(event)

    def extend(self, events: list) -> None:
        self._queue.extend(events)

    def drain(self) -> list:
        """Every queued event, oldest first, and an empty queue."""
        out, self._queue = self._queue, []
        return out

    def __iter__(self) -> Iterator:
        """The queued events, without draining them."""
        return iter(self._queue)

    def __len__(self) -> int:
        return len(self._queue)
