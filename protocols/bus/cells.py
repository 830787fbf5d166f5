"""One agent's state subscriptions: the 3 × 3 cells around its own, as Zenoh ring channels.

Zenoh's own threads put each state in the ring of its cell, with no Python involved; the agent
reads them all at its tick (`drain`), so a state costs no thread hand-off (`bench/agent_ingest.py`).
A ring keeps the newest `capacity` states: only a reader stalled for seconds loses any.
`follow` moves the block when the vehicle changes cell: new cells first, then the cells left
behind are drained (what they hold is still news) and undeclared.

Rings are read one after another, so a sender that has just changed cell can be read newest
first; a table ordered by sequence numbers then drops the older state as a duplicate.
"""

from __future__ import annotations

from collections.abc import Callable

import zenoh

from . import keys

#: States kept per cell between two reads: far more than a cell's vehicles publish in a period.
RING_CAPACITY = 1024


class CellSubscriptions:
    def __init__(self, session: zenoh.Session, mission: str, capacity: int = RING_CAPACITY) -> None:
        self.session = session
        self.mission = keys.check_mission(mission)
        self.capacity = capacity
        self.cell: keys.Cell | None = None
        self._rings: dict[keys.Cell, zenoh.Subscriber] = {}

    def __len__(self) -> int:
        return len(self._rings)

    def follow(self, cell: keys.Cell, deliver: Callable[[bytes], None]) -> bool:
        """Hear the cells around ``cell``; True if that changed the subscriptions."""
        if cell == self.cell:
            return False
        self.cell = cell
        wanted = keys.cells_around(cell)
        for c in wanted:
            if c not in self._rings:
                self._rings[c] = self.session.declare_subscriber(
                    keys.cell_states(self.mission, c), zenoh.handlers.RingChannel(self.capacity)
                )
        left = [self._rings.pop(c) for c in list(self._rings) if c not in wanted]
        _drain(left, deliver)
        for sub in left:
            sub.undeclare()
        return True

    def drain(self, deliver: Callable[[bytes], None]) -> None:
        """Hand every state received since the last drain to ``deliver``, ring by ring."""
        _drain(self._rings.values(), deliver)

    def close(self) -> None:
        for sub in self._rings.values():
            sub.undeclare()
        self._rings.clear()
        self.cell = None


def _drain(rings, deliver: Callable[[bytes], None]) -> None:
    for ring in rings:
        while (sample := ring.try_recv()) is not None:
            deliver(sample.payload.to_bytes())
