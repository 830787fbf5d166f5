"""Fault injection on a channel: packet loss, latency, jitter and link cuts.

The :class:`LinkShaper` sits between two ends of a channel (an emulated vehicle and its
transports, or an agent and the bus), in both directions, and works on whole packets, never
inside a parser. It is sans-I/O: :meth:`LinkShaper.admit` says whether a packet passes and after
what delay, and the asyncio adapter does the waiting. Every random draw comes from the generator
it is given, so a run is reproducible from its seed.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from protocols.tables import check_number


@dataclass(frozen=True)
class LinkFaults:
    """Channel impairments, applied independently to each direction."""

    #: Probability that a packet is lost, 0..1.
    loss: float = 0.0
    #: Added one-way delay, simulated seconds.
    latency_s: float = 0.0
    #: Extra delay drawn uniformly from [0, jitter_s] per packet. Order is kept (like a stream).
    jitter_s: float = 0.0

    def validate(self, name: str) -> None:
        check_number(self.loss, f"{name}.loss", ge=0.0, le=1.0)
        check_number(self.latency_s, f"{name}.latency_s", ge=0.0, le=60.0)
        check_number(self.jitter_s, f"{name}.jitter_s", ge=0.0, le=60.0)

    @property
    def active(self) -> bool:
        return self.loss > 0.0 or self.latency_s > 0.0 or self.jitter_s > 0.0


class Direction(enum.IntEnum):
    UPLINK = 0  # ground station -> vehicle
    DOWNLINK = 1  # vehicle -> ground station


class LinkShaper:
    """Decides, per packet, drop or delay. One per vehicle channel."""

    def __init__(self, faults: LinkFaults, rng: np.random.Generator) -> None:
        self.faults = faults
        self._rng = rng
        self.cut_until = -np.inf
        # Release time of the last packet per direction: jitter never reorders.
        self._last_release = [-np.inf, -np.inf]
        self.dropped = [0, 0]
        self.cut_dropped = [0, 0]

    def cut(self, now: float, duration_s: float) -> None:
        """Silence the link both ways from ``now`` for ``duration_s``."""
        self.cut_until = max(self.cut_until, now + duration_s)

    def is_cut(self, now: float) -> bool:
        return now < self.cut_until

    def admit(self, direction: Direction, now: float) -> float | None:
        """``None`` to drop the packet, else the delay (s, simulated) before it is delivered."""
        if now < self.cut_until:
            self.cut_dropped[direction] += 1
            return None
        faults = self.faults
        if not faults.active:
            return 0.0
        if faults.loss > 0.0 and self._rng.random() < faults.loss:
            self.dropped[direction] += 1
            return None
        delay = faults.latency_s
        if faults.jitter_s > 0.0:
            delay += faults.jitter_s * self._rng.random()
        release = max(now + delay, self._last_release[direction])
        self._last_release[direction] = release
        return release - now
