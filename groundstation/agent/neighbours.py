"""What one agent knows of the other vehicles: their latest states from the bus, sans-I/O.

`NeighbourTable.ingest(data, rx_at)` decodes and validates one state payload and keeps it if it is
news. Time is mission seconds on this agent's clock; a payload's stamp (the sender's UNIX time of
the position) is mapped onto it by a `StampClock`.

- Per sender, the boot id and sequence number order the states: within one boot only a higher
  sequence number is news (duplicates and reordered states are dropped, gaps are counted as lost);
  a new boot id is a restarted agent and is accepted if its stamp is newer than what we have
  (a late state of the old boot cannot undo the restart).
- A state's age counts from when its position was measured: the earlier of its receipt and its
  stamp. The stamp ages a position the sender keeps publishing while its own link is stale; the
  receipt (in the agent, the tick that drains it: up to a period after its arrival) bounds the
  age when the sender's clock is ahead of ours (a clock behind ours makes its
  states look older, the safe side). Stamps more than `max_future_s` ahead of our clock are
  refused (a clock that wrong cannot be trusted); clocks of different machines must be
  synchronised (NTP) to well below `stale_after_s`.
- States claiming our own system id, out-of-range positions or speeds and malformed payloads are
  counted and dropped. At most `max_entries` senders are kept (the oldest is evicted), and a
  sender silent for `forget_after_s` is forgotten.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from groundstation.vehicles.events import EventQueue
from protocols.bus.payload import ROBOT_UNKNOWN, Flag, PayloadError, Phase, StampClock, VehicleState

#: Positions farther than this from the mission origin (m), or faster than this (m/s), are not
#: a vehicle of this mission.
MAX_RANGE_M = 100_000.0
MAX_SPEED_M_S = 100.0


@dataclass
class NeighbourCounters:
    accepted: int = 0
    duplicate: int = 0  # same boot, sequence number not newer
    old_boot: int = 0  # a state of a boot that has been replaced
    restarts: int = 0  # a sender came back with a new boot id
    lost: int = 0  # gaps in sequence numbers
    malformed: int = 0
    own_sysid: int = 0  # another sender with our system id
    future: int = 0
    implausible: int = 0
    forgotten: int = 0
    evicted: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(slots=True)
class Neighbour:
    state: VehicleState
    rx_at: float
    seen_at: float  # when its position was measured, on our clock
    since: float  # first heard from this boot


@dataclass(frozen=True)
class NeighbourView:
    """The table at one instant, as arrays in the order of ``sysids``."""

    sysids: np.ndarray  # (N,) int
    pos_enu_m: np.ndarray  # (N, 3)
    vel_enu_mps: np.ndarray  # (N, 3)
    age_s: np.ndarray  # (N,)
    phase: np.ndarray  # (N,) Phase values
    flags: np.ndarray  # (N,) Flag values
    clearance_m: np.ndarray | None = None  # (N,) each one's position clearance (None: 0)
    robots: np.ndarray | None = None  # (N,) each one's robot id, ROBOT_UNKNOWN if it gave none

    def __post_init__(self) -> None:
        if self.clearance_m is None:
            object.__setattr__(self, "clearance_m", np.zeros(len(self.sysids)))
        if self.robots is None:
            object.__setattr__(self, "robots", np.full(len(self.sysids), ROBOT_UNKNOWN))

    def __len__(self) -> int:
        return len(self.sysids)

    @classmethod
    def empty(cls) -> NeighbourView:
        z = np.zeros(0)
        return cls(np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros((0, 3)), z,
                   z.astype(int), z.astype(int))  # fmt: skip


@dataclass
class NeighbourTable:
    own_sysid: int
    clock: StampClock
    forget_after_s: float
    max_entries: int = 1024
    max_future_s: float = 5.0
    entries: dict[int, Neighbour] = field(default_factory=dict)
    counters: NeighbourCounters = field(default_factory=NeighbourCounters)
    events: EventQueue = field(default_factory=EventQueue)

    def ingest(self, data: bytes, rx_at: float) -> VehicleState | None:
        """Apply one payload received at mission time ``rx_at``; returns the state if kept."""
        c = self.counters
        try:
            state = VehicleState.decode(data)
        except PayloadError:
            c.malformed += 1
            return None
        if state.sysid == self.own_sysid:
            c.own_sysid += 1
            return None
        stamp_at = self.clock.mission_of(state.stamp_ns)
        if stamp_at > rx_at + self.max_future_s * self.clock.speedup:
            c.future += 1
            return None
        pos, vel = np.asarray(state.pos_enu_m), np.asarray(state.vel_enu_mps)
        if np.abs(pos).max() > MAX_RANGE_M or np.linalg.norm(vel) > MAX_SPEED_M_S:
            c.implausible += 1
            return None
        seen_at = min(rx_at, stamp_at)
        known = self.entries.get(state.sysid)
        if known is not None:
            old = known.state
            if state.boot_id == old.boot_id:
                if state.seq <= old.seq:
                    c.duplicate += 1
                    return None
                c.lost += state.seq - old.seq - 1
                known.state, known.rx_at, known.seen_at = state, rx_at, seen_at
                c.accepted += 1
                return state
            if stamp_at <= self.clock.mission_of(old.stamp_ns):
                c.old_boot += 1
                return None
            c.restarts += 1
            self.events.notice(f"vehicle {state.sysid} restarted (boot {state.boot_id:#010x})")
        elif len(self.entries) >= self.max_entries:
            oldest = min(self.entries, key=lambda s: self.entries[s].seen_at)
            del self.entries[oldest]
            c.evicted += 1
        if known is None:
            self.events.notice(f"vehicle {state.sysid} heard ({state.phase.name.lower()})")
        self.entries[state.sysid] = Neighbour(state, rx_at, seen_at, rx_at)
        c.accepted += 1
        return state

    def expire(self, now: float) -> None:
        """Forget senders silent for longer than forget_after_s."""
        gone = [s for s, n in self.entries.items() if now - n.seen_at > self.forget_after_s]
        for sysid in gone:
            del self.entries[sysid]
            self.counters.forgotten += 1
            self.events.notice(f"vehicle {sysid} forgotten (silent {self.forget_after_s:g} s)")

    def view(self, now: float) -> NeighbourView:
        """Every sender still known, sorted by system id."""
        if not self.entries:
            return NeighbourView.empty()
        ids = sorted(self.entries)
        ns = [self.entries[s] for s in ids]
        return NeighbourView(
            sysids=np.array(ids, dtype=int),
            pos_enu_m=np.array([n.state.pos_enu_m for n in ns], dtype=float),
            vel_enu_mps=np.array([n.state.vel_enu_mps for n in ns], dtype=float),
            age_s=np.array([max(0.0, now - n.seen_at) for n in ns]),
            phase=np.array([int(n.state.phase) for n in ns], dtype=int),
            flags=np.array([int(n.state.flags) for n in ns], dtype=int),
            clearance_m=np.array([n.state.clearance_m for n in ns], dtype=float),
            robots=np.array([n.state.robot for n in ns], dtype=int),
        )


#: On the ground: not an obstacle for vehicles in the air.
GROUND_PHASES = frozenset({Phase.IDLE, Phase.PREPARING, Phase.LANDED})
#: Taking part in the coverage (as the central service's vehicles under control).
COVERAGE_PHASES = frozenset({Phase.STAGING, Phase.STAGED, Phase.COVERING, Phase.HOLDING})


def has_flag(flags: np.ndarray, flag: Flag) -> np.ndarray:
    return (np.asarray(flags, dtype=int) & int(flag)) != 0


def in_phases(phase: np.ndarray, phases: frozenset[Phase]) -> np.ndarray:
    return np.isin(np.asarray(phase, dtype=int), [int(p) for p in phases])
