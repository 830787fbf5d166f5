"""Collision avoidance and flight limits: control-barrier-function filters (paper Sec. IV).

Pure: numpy, scipy.sparse and OSQP; no I/O, no asyncio. See `filter` for the API and the
fallback semantics, `barriers` for the rows, `obstacles` for the rows against vehicles that do
not take our inputs, `active_set` for eq. 13's per-robot QPs solved without OSQP and `qp` for
the OSQP problem.
"""

from groundstation.safety.config import DEFAULTS, SafetyConfig, parse_safety, widened
from groundstation.safety.filter import FilterCounters, FilterResult, FilterStatus, SafetyFilter
from groundstation.safety.obstacles import Obstacles

__all__ = [
    "DEFAULTS",
    "FilterCounters",
    "FilterResult",
    "FilterStatus",
    "Obstacles",
    "SafetyConfig",
    "SafetyFilter",
    "parse_safety",
    "widened",
]
