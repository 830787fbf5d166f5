"""The [mission] section: how a scenario is flown on real MAVLink links.

    [mission]
    origin = [-35.363262, 149.165237, 584.0]  # lat, lon (deg), alt AMSL (m) of the domain's (0, 0)
    scale = 10.0                   # metres per domain unit
    vehicles = ["tcp:127.0.0.1:5760", "tcp:127.0.0.1:5770"]   # one connection each, robot order
    # or: discover = "udpin:0.0.0.0:14550" with count = 5 (vehicles sorted by system id)
    control_rate_hz = 10.0
    takeoff_alt_m = [4.0, 9.0]     # one per vehicle, or one number; default: [[robots]] z × scale
    stage = true                   # fly to the [[robots]] start positions before coverage
    autostart = true               # false: wait for the operator's `start`
    on_failure = "continue"        # a vehicle that cannot launch: "continue" without it, or "abort"
    min_vehicles = 1               # fewer vehicles able to fly: abort
    tracking_margin_m = 0.2        # the live filter keeps d_safe + this, and fence_margin + this
                                   # (vehicles lag commands)
    position_error_floor_m = 0.1   # each vehicle's position uncertainty counts at least this ...
    max_position_error_m = 1.0     # ... and at most this: a vehicle reporting more (1 sigma, 3-D)
                                   # is not launched, and is held in the air; one reporting none
                                   # counts this much
    velocity_lag_s = 0.7           # time constant of the vehicles' velocity response (ArduCopter
                                   # SITL's); a linear [safety] alpha_gain must be ≤ 1/(4·this)
    stale_after_s = 1.0            # telemetry older than this: the vehicle is held at zero velocity
    lost_after_s = 3.0             # older than this: out of the computation until it returns
    obstacle_timeout_s = 30.0      # a lost (or not ours) airborne vehicle is kept clear of, as an
                                   # obstacle, until its telemetry is this old (its failsafe has
                                   # landed it by then); sooner once its margin outgrows the domain
    healthy_timeout_s = 120.0      # discovery -> healthy (real SITL needs ~45 s)
    arm_timeout_s = 20.0           # retries of a refused arm until this deadline
    takeoff_timeout_s = 60.0       # refused takeoffs are retried until this deadline
    stage_timeout_s = 60.0
    converge_speed = 0.01          # converged: every filtered |u| below this (domain units/s) ...
    converge_hold_s = 5.0          # ... for this long, or
    converge_plateau_s = 30.0      # H (averaged over 5 s) has improved by less than
    converge_h_tol = 0.001         # this fraction in this long (estimates that wander, as PX4
                                   # SITL's, keep the speeds up at the optimum)
    max_coverage_s = 600.0         # then land anyway
    end = "land"                   # after convergence: "land", "rtl" or "hover" (wait for operator)
    [mission.bus]                  # optional: the Zenoh bus (protocols.bus.config); `run`
                                   # then publishes states and metrics, takes commands there
    [mission.bus.tls]              # optional: mutual TLS only (the CA, this process's
                                   # certificate and key, relative to this file's folder)
    [mission.bus.acl]              # optional: the certificate names that may write on the bus
    [mission.agent]                # optional: staleness rules of `groundstation agent`
    [mission.signing]              # optional: MAVLink 2 signing of every link (config.signing)

Times are in seconds of mission time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.config.agent import AGENT_DEFAULTS, AgentConfig, parse_agent
from groundstation.config.signing import SigningConfig, parse_signing
from groundstation.config.web import WebConfig, parse_web
from protocols.bus.config import BusConfig, parse_bus
from protocols.tables import ConfigError, Table, check_number

ON_FAILURE = ("continue", "abort")
END_ACTIONS = ("land", "rtl", "hover")
_CONNECTION_KINDS = ("udpin", "tcp", "udpout")


@dataclass(frozen=True)
class MissionConfig:
    origin: tuple[float, float, float]
    scale: float
    vehicles: tuple[str, ...]  # connection strings; empty when discovering
    discover: str | None
    count: int  # vehicles to fly (len(vehicles) or the discovery count)
    control_rate_hz: float
    takeoff_alt_m: tuple[float, ...]  # one per vehicle
    stage: bool
    autostart: bool
    on_failure: str
    min_vehicles: int
    tracking_margin_m: float
    position_error_floor_m: float
    max_position_error_m: float
    velocity_lag_s: float
    stale_after_s: float
    lost_after_s: float
    healthy_timeout_s: float
    arm_timeout_s: float
    takeoff_timeout_s: float
    stage_timeout_s: float
    converge_speed: float
    converge_hold_s: float
    converge_plateau_s: float
    converge_h_tol: float
    max_coverage_s: float
    end: str
    obstacle_timeout_s: float
    bus: BusConfig | None = None  # [mission.bus]
    agent: AgentConfig = AGENT_DEFAULTS  # [mission.agent]
    web: WebConfig | None = None  # [mission.web]: the operator console
    signing: SigningConfig | None = None  # [mission.signing]

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz


def _connection(text: object, field: str) -> str:
    if not isinstance(text, str):
        raise ConfigError(field, "must be a connection string like 'tcp:127.0.0.1:5760'")
    parts = text.split(":")
    if len(parts) != 3 or parts[0] not in _CONNECTION_KINDS or not parts[1]:
        raise ConfigError(
            field, f"must be udpin:HOST:PORT, tcp:HOST:PORT or udpout:HOST:PORT, got {text!r}"
        )
    if not parts[2].isdigit() or not 0 <= int(parts[2]) <= 65535:
        raise ConfigError(field, f"port {parts[2]!r} is not a port number")
    return text


def parse_mission(table: Table, start_positions: np.ndarray, base_dir: Path) -> MissionConfig:
    """Read [mission]; ``start_positions`` (R, 3) are the scenario's robots (domain units);
    ``base_dir``: the folder relative file names are relative to."""
    origin = table.array("origin", (3,))
    check_number(origin[0], table.field("origin") + "[0]", ge=-90.0, le=90.0)
    check_number(origin[1], table.field("origin") + "[1]", ge=-180.0, le=180.0)
    scale = table.number("scale", gt=0.0)
    raw_vehicles = table.raw("vehicles", None)
    discover = table.raw("discover", None)
    if (raw_vehicles is None) == (discover is None):
        raise ConfigError(table.field("vehicles"), "give either vehicles = [...] or discover = ...")
    if raw_vehicles is not None:
        if not isinstance(raw_vehicles, list) or not raw_vehicles:
            raise ConfigError(table.field("vehicles"), "must be a non-empty array of strings")
        vehicles = tuple(
            _connection(v, f"{table.field('vehicles')}[{k}]") for k, v in enumerate(raw_vehicles)
        )
        count = len(vehicles)
        if table.has("count"):
            raise ConfigError(table.field("count"), "only used with discover")
    else:
        discover = _connection(discover, table.field("discover"))
        vehicles = ()
        count = table.integer("count", ge=1)
    if count > len(start_positions):
        raise ConfigError(
            table.field("vehicles" if vehicles else "count"),
            f"{count} vehicles but the scenario has {len(start_positions)} [[robots]]",
        )
    rate = table.number("control_rate_hz", 10.0, gt=0.0, le=100.0)
    alt = table.raw("takeoff_alt_m", None)
    if alt is None:
        takeoff = tuple(float(z) * scale for z in start_positions[:count, 2])
    elif isinstance(alt, list):
        values = table.array("takeoff_alt_m", (count,))
        for k, value in enumerate(values):
            check_number(value, f"{table.field('takeoff_alt_m')}[{k}]", gt=0.0)
        takeoff = tuple(float(v) for v in values)
    else:
        takeoff = (table.number("takeoff_alt_m", gt=0.0),) * count
    stale = table.number("stale_after_s", 1.0, gt=0.0)
    lost = table.number("lost_after_s", 3.0, gt=0.0)
    if not lost > stale:
        raise ConfigError(table.field("lost_after_s"), f"must be > stale_after_s ({stale:g})")
    min_vehicles = table.integer("min_vehicles", 1, ge=1)
    floor = table.number("position_error_floor_m", 0.1, ge=0.0)
    max_error = table.number("max_position_error_m", 1.0, gt=0.0)
    if not max_error >= floor:
        raise ConfigError(
            table.field("max_position_error_m"), f"must be ≥ position_error_floor_m ({floor:g})"
        )
    if min_vehicles > count:
        raise ConfigError(table.field("min_vehicles"), f"must be ≤ the {count} vehicles")
    config = MissionConfig(
        origin=(float(origin[0]), float(origin[1]), float(origin[2])),
        scale=scale,
        vehicles=vehicles,
        discover=discover,
        count=count,
        control_rate_hz=rate,
        takeoff_alt_m=takeoff,
        stage=table.boolean("stage", True),
        autostart=table.boolean("autostart", True),
        on_failure=table.string("on_failure", "continue", choices=ON_FAILURE),
        min_vehicles=min_vehicles,
        tracking_margin_m=table.number("tracking_margin_m", 0.2, ge=0.0),
        position_error_floor_m=floor,
        max_position_error_m=max_error,
        velocity_lag_s=table.number("velocity_lag_s", 0.7, gt=0.0),
        stale_after_s=stale,
        lost_after_s=lost,
        healthy_timeout_s=table.number("healthy_timeout_s", 120.0, gt=0.0),
        arm_timeout_s=table.number("arm_timeout_s", 20.0, gt=0.0),
        takeoff_timeout_s=table.number("takeoff_timeout_s", 60.0, gt=0.0),
        stage_timeout_s=table.number("stage_timeout_s", 60.0, gt=0.0),
        converge_speed=table.number("converge_speed", 0.01, gt=0.0),
        converge_hold_s=table.number("converge_hold_s", 5.0, ge=0.0),
        converge_plateau_s=table.number("converge_plateau_s", 30.0, gt=0.0),
        converge_h_tol=table.number("converge_h_tol", 0.001, ge=0.0),
        max_coverage_s=table.number("max_coverage_s", 600.0, gt=0.0),
        end=table.string("end", "land", choices=END_ACTIONS),
        obstacle_timeout_s=table.number("obstacle_timeout_s", 30.0, gt=0.0),
        bus=parse_bus(table.table("bus"), base_dir) if table.has("bus") else None,
        agent=parse_agent(table.table("agent")),
        web=parse_web(table.table("web"), base_dir) if table.has("web") else None,
        signing=parse_signing(table.table("signing"), base_dir) if table.has("signing") else None,
    )
    table.finish()
    return config
