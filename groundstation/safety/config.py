"""The [safety] section: typed, validated settings of the barrier filter.

All lengths are in the scenario's domain units and all times in seconds (a live mission converts
with its metres-per-unit scale). The defaults are the single source of truth (the dataclass
fields); they keep the filter on and every limit finite:

    mode = "decentralized"   eq. 13, one QP per robot; "centralized" is eq. 12; "off" drops the
                             collision barriers (pairs and obstacles: no collision avoidance,
                             offline analysis only; a live mission refuses it) but keeps every
                             limit below: speed, climb, altitude floor and ceiling, and the
                             geofence are always on
    d_safe = 0.3             minimum distance between any two robots (3-D, altitude included)
    alpha = "linear"         class-K function α(h) = alpha_gain·h; "cubic" is alpha_gain·h³
    alpha_gain = 4.0         1/s for "linear": h shrinks at most like e^(−alpha_gain·t); a loop
                             sampled every dt keeps h ≥ 0 if alpha_gain·dt ≤ 1, or always when
                             the filter is given period_s (it then caps α at h/period_s). In a
                             live mission (linear) the default is 1/(4·[mission] velocity_lag_s)
    max_speed = 1.0          horizontal speed limit, units/s
    max_climb = 0.5          vertical speed limit, units/s
    z_min = 0.2, z_max = 3.0 altitude floor and ceiling, units (z_min > 0: Assumption 1)
    fence_margin = 0.05      the geofence is the domain shrunk by this on every side, units
    horizon_s = 1.0          pairs closer than d_safe + 2·v·horizon_s are always neighbours
    obstacle_accel = 2.0     units/s²: bound on the acceleration of a vehicle we do not control
                             (an obstacle, `obstacles`); covers its velocity changing within a
                             period and the margin of a stale measurement (½·a·age²). Set it to
                             the vehicles' limit (ArduCopter WPNAV_ACCEL, PILOT_ACCEL_Z; PX4
                             MPC_ACC_HOR, MPC_ACC_UP_MAX) in domain units; 0 trusts the measured
                             velocity to stay constant
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from groundstation.coverage.domain import Rect
from protocols.tables import ConfigError, Table, check_number

MODES = ("off", "decentralized", "centralized")
ALPHAS = ("linear", "cubic")
_CHOICES = {"mode": MODES, "alpha": ALPHAS}
_BOUNDS: dict[str, dict[str, float]] = {
    "d_safe": {"gt": 0.0},
    "alpha_gain": {"gt": 0.0},
    "max_speed": {"gt": 0.0},
    "max_climb": {"gt": 0.0},
    "z_min": {"gt": 0.0},
    "z_max": {"gt": 0.0},
    "fence_margin": {"ge": 0.0},
    "horizon_s": {"gt": 0.0},
    "obstacle_accel": {"ge": 0.0},
}
_SECTION = "safety"


@dataclass(frozen=True)
class SafetyConfig:
    """Barrier-filter settings (see the module docstring for units and defaults)."""

    mode: str = "decentralized"
    d_safe: float = 0.3
    alpha: str = "linear"
    alpha_gain: float = 4.0
    max_speed: float = 1.0
    max_climb: float = 0.5
    z_min: float = 0.2
    z_max: float = 3.0
    fence_margin: float = 0.05
    horizon_s: float = 1.0
    obstacle_accel: float = 2.0

    def __post_init__(self) -> None:
        for name, choices in _CHOICES.items():
            value = getattr(self, name)
            if value not in choices:
                raise ConfigError(
                    f"{_SECTION}.{name}",
                    f"must be one of {', '.join(map(repr, choices))}, got {value!r}",
                )
        for name, bounds in _BOUNDS.items():
            check_number(getattr(self, name), f"{_SECTION}.{name}", **bounds)
        if not self.z_min < self.z_max:
            raise ConfigError(
                f"{_SECTION}.z_min",
                f"must be < {_SECTION}.z_max, got z_min = {self.z_min:g} ≥ z_max = {self.z_max:g}",
            )

    def fence(self, domain: Rect) -> Rect:
        """The geofence: the domain shrunk by fence_margin on every side."""
        m = self.fence_margin
        return Rect(domain.x_min + m, domain.x_max - m, domain.y_min + m, domain.y_max - m)


DEFAULTS = SafetyConfig()


def widened(config: SafetyConfig, margin: float) -> SafetyConfig:
    """What a live filter enforces: d_safe and fence_margin each ``margin`` (units) wider. A real
    vehicle lags its command and is seen through telemetry up to a period old, so it overshoots a
    barrier it follows a little, a pair's and the fence's alike (`[mission] tracking_margin_m`)."""
    return replace(config, d_safe=config.d_safe + margin,
                   fence_margin=config.fence_margin + margin)  # fmt: skip


def lag_bound(velocity_lag_s: float) -> float:
    """The stiffest linear alpha_gain (1/s) that a vehicle lagging ``velocity_lag_s`` follows
    without overshooting the barrier: 1/(4τ), critical damping (`groundstation.config.live`)."""
    return 1.0 / (4.0 * velocity_lag_s)


def parse_safety(
    table: Table, domain: Rect, *, velocity_lag_s: float | None = None
) -> SafetyConfig:
    """Read a [safety] table (absent keys take the defaults); ConfigError names field, reason.

    ``velocity_lag_s``: the vehicle lag τ of a scenario with a [mission]. A linear
    ``alpha_gain`` left out then defaults to 1/(4τ), the stiffest gain whose closed loop with
    that lag does not overshoot the filter's distance (`config.live.check_barrier_vs_lag`),
    instead of the single integrator's 4.0 (offline `simulate` of such a file uses it too)."""
    values: dict[str, object] = {}
    for f in fields(SafetyConfig):
        default = getattr(DEFAULTS, f.name)
        if f.name == "alpha_gain" and velocity_lag_s is not None and values["alpha"] == "linear":
            default = lag_bound(velocity_lag_s)
        if f.name in _CHOICES:
            values[f.name] = table.string(f.name, default, choices=_CHOICES[f.name])
        else:
            values[f.name] = table.number(f.name, default, **_BOUNDS[f.name])
    table.finish()
    config = SafetyConfig(**values)  # cross-field checks
    half = 0.5 * min(domain.width, domain.height)
    if not config.fence_margin < half:
        raise ConfigError(
            table.field("fence_margin"),
            f"must be < half the domain's smaller side ({half:g}), got {config.fence_margin:g}",
        )
    return config
