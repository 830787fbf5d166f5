"""Collision avoidance and flight limits: control-barrier-function filters on OSQP (paper Sec. IV).

Pure: numpy, scipy.sparse and OSQP; no I/O, no asyncio. See `filter` for the API and the
fallback semantics, `barriers` for the rows and `qp` for the OSQP problem.
"""

from .config import DEFAULTS, SafetyConfig, parse_safety
from .filter import FilterCounters, FilterResult, FilterStatus, SafetyFilter

__all__ = [
    "DEFAULTS",
    "FilterCounters",
    "FilterResult",
    "FilterStatus",
    "SafetyConfig",
    "SafetyFilter",
    "parse_safety",
]
