"""Typed, validated configuration of an emulated swarm (one source of truth for every default)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from protocols.link_faults import LinkFaults
from protocols.tables import ConfigError, check_number
from sim_vehicle.faults import FaultEvent
from sim_vehicle.flavours import FLAVOURS
from sim_vehicle.signing import TRUSTED_LINKS

#: ArduPilot SITL's default location (CMAC, Canberra): lat, lon (deg), alt AMSL (m).
DEFAULT_ORIGIN = (-35.363262, 149.165237, 584.0)
#: Highest system id a vehicle may have; 251-255 are left to ground stations and tools.
MAX_VEHICLE_SYSID = 250
LAYOUTS = ("grid", "line")
GCS_FAILSAFE_ACTIONS = ("none", "hold", "land", "rtl")


@dataclass(frozen=True)
class SwarmConfig:
    """Everything that defines an emulated swarm run.

    Vehicle ``i`` has system id ``sysid_base + i % per_network`` on network ``i // per_network``,
    where ``per_network = 251 - sysid_base`` (system ids 1-250 on one MAVLink network). It serves
    TCP on ``tcp_base + 10 * i`` (``tcp_base = 0``: a free port each, ``None``: no TCP) and, with
    ``udp_out = (host, port)``, sends from its own UDP socket to ``(host, port + network)``.
    Times are in simulated seconds; ``speedup`` scales simulated time against wall time.
    """

    count: int = 1
    flavour: str = "ardupilot"
    sysid_base: int = 1
    origin: tuple[float, float, float] = DEFAULT_ORIGIN
    spacing_m: float = 5.0
    layout: str = "grid"
    tcp_host: str = "127.0.0.1"
    tcp_base: int | None = 5760
    udp_out: tuple[str, int] | None = None
    #: Local address of each vehicle's UDP socket; None: loopback if udp_out is, else all.
    udp_bind_host: str | None = None
    mavlink_version: int = 2
    #: Simulated seconds from power-on until the EKF uses GPS (the SITL start-up, shortened).
    boot_time_s: float = 5.0
    speedup: float = 1.0
    seed: int = 0
    physics_hz: float = 50.0
    #: Standard deviation of the reported position noise (true state stays noise-free), metres.
    pos_noise_m: float = 0.0
    #: In flight, the home altitude jumps between two levels this far apart (metres; 0: off),
    #: and relative altitudes with it, as PX4 SITL's did; the local solution and the AMSL
    #: altitude stay smooth (`sensors.AltitudeJitter`).
    alt_jitter_m: float = 0.0
    #: Each axis of the velocity estimate is off by a Gauss-Markov bias of this standard
    #: deviation (m/s, vertical half; 0: off), so a vehicle following velocity commands flies
    #: them that far off, as PX4 SITL's SIH did (`sensors.VelocityBias`).
    velocity_bias_m_s: float = 0.0
    faults: LinkFaults = field(default_factory=LinkFaults)
    fault_events: tuple[FaultEvent, ...] = ()
    #: Sets the flavour's GCS-loss failsafe parameter; None keeps the autopilot default (off).
    gcs_failsafe: str | None = None
    #: Parameter overrides applied to every vehicle at power-on, by autopilot parameter name.
    params: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    #: Every vehicle starts with this MAVLink 2 signing key (32 bytes; None: unsigned until a
    #: SETUP_SIGNING). Only flavours that support signing use it.
    signing_key: bytes | None = field(default=None, repr=False)
    #: The link that accepts unsigned frames once signing is on: "tcp" (ArduPilot's channel 0,
    #: SITL's SERIAL0), "udp", or "none".
    trusted_link: str = "tcp"

    def __post_init__(self) -> None:
        object.__setattr__(self, "params", MappingProxyType(dict(self.params)))
        self.validate()

    @property
    def per_network(self) -> int:
        return MAX_VEHICLE_SYSID + 1 - self.sysid_base

    def sysid(self, index: int) -> int:
        return self.sysid_base + index % self.per_network

    def network(self, index: int) -> int:
        return index // self.per_network

    def tcp_port(self, index: int) -> int | None:
        """Port to bind for vehicle ``index`` (0 = any free port, None = no TCP)."""
        if self.tcp_base is None:
            return None
        return 0 if self.tcp_base == 0 else self.tcp_base + 10 * index

    def udp_target(self, index: int) -> tuple[str, int] | None:
        if self.udp_out is None:
            return None
        host, port = self.udp_out
        return host, port + self.network(index)

    def bind_host_for_udp(self) -> str:
        if self.udp_bind_host is not None:
            return self.udp_bind_host
        assert self.udp_out is not None
        return "127.0.0.1" if self.udp_out[0] in ("127.0.0.1", "localhost") else "0.0.0.0"

    def validate(self) -> None:
        """Raise ConfigError naming the first bad field and why."""
        _integer(self.count, "count", lo=1)
        if self.flavour not in FLAVOURS:
            raise ConfigError(
                "flavour", f"must be one of {', '.join(FLAVOURS)}, got {self.flavour!r}"
            )
        _integer(self.sysid_base, "sysid_base", lo=1, hi=MAX_VEHICLE_SYSID)
        if not (isinstance(self.origin, tuple) and len(self.origin) == 3):
            raise ConfigError("origin", "must be (lat, lon, alt)")
        check_number(self.origin[0], "origin.lat", ge=-90.0, le=90.0)
        check_number(self.origin[1], "origin.lon", ge=-180.0, le=180.0)
        check_number(self.origin[2], "origin.alt", ge=-500.0, le=10000.0)
        check_number(self.spacing_m, "spacing_m", ge=0.0, le=10000.0)
        if self.layout not in LAYOUTS:
            raise ConfigError("layout", f"must be one of {', '.join(LAYOUTS)}, got {self.layout!r}")
        if self.tcp_base is not None:
            _integer(self.tcp_base, "tcp_base", lo=0, hi=65535)
            if self.tcp_base and self.tcp_base + 10 * (self.count - 1) > 65535:
                raise ConfigError("tcp_base", f"{self.count} vehicles need ports past 65535")
        if self.udp_out is not None:
            host, port = self.udp_out
            if not isinstance(host, str) or not host:
                raise ConfigError("udp_out", "host must be a non-empty string")
            _integer(port, "udp_out.port", lo=1, hi=65535)
            if port + self.network(self.count - 1) > 65535:
                raise ConfigError("udp_out.port", "too high for the number of networks needed")
        if self.tcp_base is None and self.udp_out is None:
            raise ConfigError("tcp_base", "no endpoint: give a TCP base port or udp_out")
        if self.mavlink_version not in (1, 2):
            raise ConfigError("mavlink_version", f"must be 1 or 2, got {self.mavlink_version!r}")
        check_number(self.boot_time_s, "boot_time_s", ge=0.0, le=600.0)
        check_number(self.speedup, "speedup", gt=0.0, le=100.0)
        _integer(self.seed, "seed", lo=0)
        check_number(self.physics_hz, "physics_hz", ge=10.0, le=400.0)
        check_number(self.pos_noise_m, "pos_noise_m", ge=0.0, le=100.0)
        check_number(self.alt_jitter_m, "alt_jitter_m", ge=0.0, le=100.0)
        check_number(self.velocity_bias_m_s, "velocity_bias_m_s", ge=0.0, le=10.0)
        self.faults.validate("faults")
        for k, event in enumerate(self.fault_events):
            event.validate(f"fault_events[{k}]", self.count)
        if self.gcs_failsafe is not None and self.gcs_failsafe not in GCS_FAILSAFE_ACTIONS:
            raise ConfigError(
                "gcs_failsafe",
                f"must be one of {', '.join(GCS_FAILSAFE_ACTIONS)}, got {self.gcs_failsafe!r}",
            )
        if self.signing_key is not None and len(self.signing_key) != 32:
            raise ConfigError("signing_key", f"must be 32 bytes, got {len(self.signing_key)}")
        if self.trusted_link not in TRUSTED_LINKS:
            raise ConfigError(
                "trusted_link",
                f"must be one of {', '.join(TRUSTED_LINKS)}, got {self.trusted_link!r}",
            )
        known = FLAVOURS[self.flavour].param_names()
        for name, value in self.params.items():
            if name not in known:
                raise ConfigError(f"params.{name}", f"unknown {self.flavour} parameter")
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ConfigError(f"params.{name}", f"must be a finite number, got {value!r}")


def _integer(value: object, name: str, *, lo: int, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(name, f"must be an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        bounds = f"≥ {lo}" if hi is None else f"in {lo}..{hi}"
        raise ConfigError(name, f"must be {bounds}, got {value}")
    return value
