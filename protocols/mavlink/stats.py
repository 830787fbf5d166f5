"""Link statistics: message rates in and out, loss from sequence gaps, age of the last message.

Rates are counted in one-second buckets over a sliding window, so a report costs O(window) and
recording costs O(1). Loss comes from the parser's per-source sequence tracking
(:class:`~protocols.mavlink.codec.SourceStats`). Time is an argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


class RateMeter:
    """Events per second over the last ``window_s`` whole seconds (the current one excluded)."""

    __slots__ = ("_buckets", "_current", "_second", "window_s")

    def __init__(self, window_s: int = 5) -> None:
        self.window_s = window_s
        self._buckets = [0] * window_s
        self._second = -1
        self._current = 0

    def add(self, now: float, n: int = 1) -> None:
        self._advance(now)
        self._current += n

    def rate(self, now: float) -> float:
        self._advance(now)
        return sum(self._buckets) / self.window_s

    def _advance(self, now: float) -> None:
        second = math.floor(now)
        if second == self._second:
            return
        if self._second >= 0:
            steps = min(second - self._second, self.window_s + 1)
            for k in range(steps):
                self._buckets[(self._second + k) % self.window_s] = self._current if k == 0 else 0
        self._second = second
        self._current = 0


@dataclass(frozen=True)
class LinkReport:
    """What an operator sees of one link."""

    rate_in_hz: float
    rate_out_hz: float
    loss_pct: float
    age_s: float  # since the last message; inf if none yet


class LinkStats:
    """Counts of one vehicle's link (both directions)."""

    __slots__ = ("frames_in", "frames_out", "last_rx", "rx", "tx")

    def __init__(self, window_s: int = 5) -> None:
        self.rx = RateMeter(window_s)
        self.tx = RateMeter(window_s)
        self.frames_in = 0
        self.frames_out = 0
        self.last_rx = -math.inf

    def received(self, now: float, n: int = 1) -> None:
        self.rx.add(now, n)
        self.frames_in += n
        self.last_rx = now

    def sent(self, now: float, n: int = 1) -> None:
        self.tx.add(now, n)
        self.frames_out += n

    def report(self, now: float, frames: int = 0, lost: int = 0) -> LinkReport:
        """``frames``/``lost``: the source's received and missing frames by sequence number."""
        total = frames + lost
        return LinkReport(
            rate_in_hz=self.rx.rate(now),
            rate_out_hz=self.tx.rate(now),
            loss_pct=100.0 * lost / total if total else 0.0,
            age_s=now - self.last_rx,
        )
