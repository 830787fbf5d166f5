"""Per-vehicle telemetry schedule: message id -> interval, as SET_MESSAGE_INTERVAL defines it."""

from __future__ import annotations

import math
from collections.abc import Mapping

#: Fastest stream the emulator produces: one message per physics step at 50 Hz.
MIN_INTERVAL_S = 0.02


class StreamScheduler:
    """Due times of each message stream, in simulated seconds.

    ``phase`` (0..1) offsets every stream's first message by that fraction of its interval, so the
    vehicles of a swarm do not all transmit in the same physics step.
    """

    def __init__(self, defaults_hz: Mapping[int, float], phase: float) -> None:
        self._defaults = {msg_id: 1.0 / hz for msg_id, hz in defaults_hz.items() if hz > 0}
        self.phase = phase
        self.intervals: dict[int, float] = dict(self._defaults)
        self._due: dict[int, float] = {}
        self._start = math.inf

    def start(self, now: float) -> None:
        self._start = now
        self._due = {m: now + self.phase * iv for m, iv in self.intervals.items()}

    def set_interval(self, msg_id: int, interval_s: float | None, now: float) -> None:
        """``None`` restores the default, ``0`` or negative stops the stream."""
        if interval_s is None:
            interval_s = self._defaults.get(msg_id, 0.0)
        if interval_s <= 0.0:
            self.intervals.pop(msg_id, None)
            self._due.pop(msg_id, None)
            return
        interval_s = max(interval_s, MIN_INTERVAL_S)
        self.intervals[msg_id] = interval_s
        if math.isfinite(self._start):
            self._due[msg_id] = now + self.phase * interval_s

    def interval(self, msg_id: int) -> float | None:
        return self.intervals.get(msg_id)

    def due(self, now: float) -> list[int]:
        """Ids of the messages due at ``now``; each is rescheduled one interval on."""
        out = []
        for msg_id, when in self._due.items():
            if when <= now:
                out.append(msg_id)
                interval = self.intervals[msg_id]
                nxt = when + interval
                # After a stall, resume the rhythm instead of sending a burst.
                self._due[msg_id] = nxt if nxt > now else now + interval
        return out

    def next_due(self) -> float:
        return min(self._due.values(), default=math.inf)
