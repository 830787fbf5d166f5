"""Vehicle-level faults for the emulator; channel faults are `protocols.link_faults`.

Vehicle-level faults (death, GPS loss, battery failsafe, a refused arm, a duplicate system id) act
on the vehicle or the swarm; :class:`FaultEvent` schedules any of them at a simulated time.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from protocols.tables import ConfigError, check_number


class GpsFault(enum.Enum):
    """What a GPS failure looks like from the ground."""

    OK = "ok"
    #: Fix kept but poor: large noise and a wandering offset, 2D fix, glitch flag set.
    DEGRADED = "degraded"
    #: No fix: the estimator loses absolute position and the vehicle's failsafe lands it.
    NO_FIX = "no_fix"


class FaultKind(enum.Enum):
    LINK_CUT = "link_cut"  # arg: duration (s)
    KILL = "kill"
    GPS_DEGRADED = "gps_degraded"  # arg: duration (s), 0 = until the end
    GPS_NO_FIX = "gps_no_fix"  # arg: duration (s), 0 = until the end
    BATTERY_FAILSAFE = "battery_failsafe"
    DUPLICATE_SYSID = "duplicate_sysid"
    ARM_REFUSED = "arm_refused"  # arg: duration (s), 0 = until the end


@dataclass(frozen=True)
class FaultEvent:
    """A fault applied at simulated time ``at_s`` to vehicle ``index`` (None: all vehicles)."""

    at_s: float
    kind: FaultKind
    index: int | None = None
    duration_s: float = 0.0

    def validate(self, name: str, count: int) -> None:
        check_number(self.at_s, f"{name}.at_s", ge=0.0)
        check_number(self.duration_s, f"{name}.duration_s", ge=0.0)
        if self.index is not None and not 0 <= self.index < count:
            raise ConfigError(f"{name}.index", f"must be in 0..{count - 1}, got {self.index}")
        if self.kind is FaultKind.LINK_CUT and self.duration_s <= 0.0:
            raise ConfigError(f"{name}.duration_s", "a link cut needs a duration > 0")
        if self.kind is FaultKind.DUPLICATE_SYSID and self.index is None:
            raise ConfigError(f"{name}.index", "a duplicate system id needs one vehicle index")
