"""The ``sim-vehicle`` command: N emulated MAVLink multicopters in one process.

Faults are scheduled at simulated times: ``--kill 30@2`` kills vehicle 2 at t = 30 s,
``--link-cut 20:5`` cuts every vehicle's link at t = 20 s for 5 s, ``--gps-loss 40:10@1`` loses
vehicle 1's fix for 10 s (``--gps-degraded`` degrades it instead), ``--battery-failsafe 60@3``
drains vehicle 3's battery to its failsafe level, ``--refuse-arm 0@1`` makes vehicle 1 refuse
every arm request (an arm-time check fails while its pre-arm checks pass; ``--refuse-arm 0:30@1``
for 30 s), ``--duplicate-sysid 10@0`` starts a second vehicle claiming vehicle 0's system id.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from protocols.link_faults import LinkFaults
from protocols.mavlink.signing import SigningKeyError, read_key
from protocols.tables import ConfigError
from sim_vehicle.config import GCS_FAILSAFE_ACTIONS, LAYOUTS, SwarmConfig
from sim_vehicle.faults import FaultEvent, FaultKind
from sim_vehicle.flavours import FLAVOURS
from sim_vehicle.server import Swarm
from sim_vehicle.signing import TRUSTED_LINKS

log = logging.getLogger("sim_vehicle")

_DEFAULTS = SwarmConfig()
_TIMED_FAULTS = {
    "kill": FaultKind.KILL,
    "link_cut": FaultKind.LINK_CUT,
    "gps_loss": FaultKind.GPS_NO_FIX,
    "gps_degraded": FaultKind.GPS_DEGRADED,
    "battery_failsafe": FaultKind.BATTERY_FAILSAFE,
    "refuse_arm": FaultKind.ARM_REFUSED,
    "duplicate_sysid": FaultKind.DUPLICATE_SYSID,
}
#: How each timed fault flag is written (a duration of 0 or none: until the end).
_FAULT_SPECS = {
    "link_cut": "T:DURATION[@I]",
    "gps_loss": "T:DURATION[@I]",
    "gps_degraded": "T:DURATION[@I]",
    "refuse_arm": "T[:DURATION][@I]",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sim-vehicle",
        description="N emulated MAVLink multicopters (ArduCopter- or PX4-like) in one process.",
        epilog=" ".join(__doc__.split("\n\n", 1)[1].split()),
    )
    d = _DEFAULTS
    p.add_argument("--count", type=int, default=d.count, help="number of vehicles")
    p.add_argument("--flavour", choices=tuple(FLAVOURS), default=d.flavour)
    p.add_argument("--sysid-base", type=int, default=d.sysid_base, help="system id of vehicle 0")
    p.add_argument(
        "--origin",
        default=",".join(repr(c) for c in d.origin),  # exact: :g would move the homes ~20 m
        help="LAT,LON,ALT the homes are laid out around (default %(default)s)",
    )
    p.add_argument(
        "--spacing", type=float, default=d.spacing_m, help="metres between homes (0: one home)"
    )
    p.add_argument("--layout", choices=LAYOUTS, default=d.layout)
    p.add_argument(
        "--tcp-base",
        type=int,
        default=d.tcp_base,
        help="vehicle i serves TCP on this + 10 i (0: any free port; default %(default)s)",
    )
    p.add_argument("--no-tcp", action="store_true", help="serve no TCP (use with --udp-out)")
    p.add_argument("--tcp-host", default=d.tcp_host)
    p.add_argument(
        "--udp-out",
        metavar="HOST:PORT",
        help="every vehicle also sends from its own UDP socket to this ground station "
        "(vehicles past system id 250 use the next ports, one network each)",
    )
    p.add_argument("--udp-bind", metavar="HOST", help="local address of the UDP sockets")
    p.add_argument("--mavlink", type=int, choices=(1, 2), default=d.mavlink_version)
    p.add_argument(
        "--boot-time",
        type=float,
        default=d.boot_time_s,
        help="simulated seconds until the EKF uses GPS (SITL: ~40; 0: instant)",
    )
    p.add_argument("--speedup", type=float, default=d.speedup)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--physics-hz", type=float, default=d.physics_hz)
    p.add_argument("--pos-noise", type=float, default=d.pos_noise_m, help="metres, 1 sigma")
    p.add_argument(
        "--velocity-bias",
        type=float,
        default=d.velocity_bias_m_s,
        metavar="M/S",
        help="each axis of the velocity estimate is off by a slowly varying bias of this "
        "standard deviation (vertical: half), so velocity commands are flown that far off, as "
        "PX4 SITL's SIH did (0.25 reproduces it); positions stay true",
    )
    p.add_argument(
        "--alt-jitter",
        type=float,
        default=d.alt_jitter_m,
        metavar="M",
        help="in flight, the home altitude, and with it GLOBAL_POSITION_INT.relative_alt and "
        "ALTITUDE.altitude_relative, jumps between two levels M metres apart every few tenths of "
        "a second, as PX4 SITL's did; the local position stays smooth",
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="autopilot parameter for every vehicle (repeatable)",
    )
    p.add_argument("--gcs-failsafe", choices=GCS_FAILSAFE_ACTIONS, help="action on GCS loss")
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="every vehicle starts with this MAVLink 2 signing key (32 raw bytes or 64 hex "
        "digits, mode 0600), as if SETUP_SIGNING had installed it (ArduPilot flavour)",
    )
    p.add_argument(
        "--trusted-link",
        choices=TRUSTED_LINKS,
        default=d.trusted_link,
        help="the link that accepts unsigned frames while signing is on (ArduPilot trusts "
        "channel 0, SITL's SERIAL0: tcp; default %(default)s)",
    )
    faults = p.add_argument_group("link faults (every vehicle, both directions)")
    faults.add_argument("--loss", type=float, default=0.0, metavar="PCT", help="packet loss %%")
    faults.add_argument("--latency", type=float, default=0.0, metavar="MS")
    faults.add_argument("--jitter", type=float, default=0.0, metavar="MS")
    timed = p.add_argument_group("timed faults (simulated seconds; @I: one vehicle, else all)")
    for name in _TIMED_FAULTS:
        spec = _FAULT_SPECS.get(name, "T[@I]")
        timed.add_argument("--" + name.replace("_", "-"), action="append", default=[], metavar=spec)
    p.add_argument(
        "--duration", type=float, help="stop after this many simulated seconds (default: run)"
    )
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def _origin(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise ConfigError("origin", f"must be LAT,LON,ALT, got {text!r}")
    try:
        lat, lon, alt = (float(x) for x in parts)
    except ValueError:
        raise ConfigError("origin", f"must be three numbers, got {text!r}") from None
    return lat, lon, alt


def _host_port(text: str, name: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ConfigError(name, f"must be HOST:PORT, got {text!r}")
    try:
        return host, int(port)
    except ValueError:
        raise ConfigError(name, f"port must be an integer, got {port!r}") from None


def _params(items: list[str]) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise ConfigError("param", f"must be NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"params.{name}", f"must be a number, got {value!r}") from None
    return out


def _event(kind: FaultKind, text: str, name: str) -> FaultEvent:
    when, _, index_text = text.partition("@")
    at_text, _, duration_text = when.partition(":")
    try:
        at_s = float(at_text)
        duration_s = float(duration_text) if duration_text else 0.0
        index = int(index_text) if index_text else None
    except ValueError:
        raise ConfigError(name, f"cannot read {text!r}") from None
    return FaultEvent(at_s=at_s, kind=kind, index=index, duration_s=duration_s)


def config_from_args(args: argparse.Namespace) -> SwarmConfig:
    if not 0.0 <= args.loss <= 100.0:
        raise ConfigError("loss", f"must be a percentage in 0..100, got {args.loss:g}")
    events = tuple(
        _event(kind, text, name)
        for name, kind in _TIMED_FAULTS.items()
        for text in getattr(args, name)
    )
    return SwarmConfig(
        count=args.count,
        flavour=args.flavour,
        sysid_base=args.sysid_base,
        origin=_origin(args.origin),
        spacing_m=args.spacing,
        layout=args.layout,
        tcp_host=args.tcp_host,
        tcp_base=None if args.no_tcp else args.tcp_base,
        udp_out=_host_port(args.udp_out, "udp_out") if args.udp_out else None,
        udp_bind_host=args.udp_bind,
        mavlink_version=args.mavlink,
        boot_time_s=args.boot_time,
        speedup=args.speedup,
        seed=args.seed,
        physics_hz=args.physics_hz,
        pos_noise_m=args.pos_noise,
        alt_jitter_m=args.alt_jitter,
        velocity_bias_m_s=args.velocity_bias,
        faults=LinkFaults(
            loss=args.loss / 100.0, latency_s=args.latency / 1000.0, jitter_s=args.jitter / 1000.0
        ),
        fault_events=events,
        gcs_failsafe=args.gcs_failsafe,
        params=_params(args.param),
        signing_key=_signing_key(args.signing_key),
        trusted_link=args.trusted_link,
    )


def _signing_key(path: str | None) -> bytes | None:
    if path is None:
        return None
    try:
        return read_key(Path(path))
    except SigningKeyError as err:
        raise ConfigError("signing-key", str(err)) from None


async def run(config: SwarmConfig, duration_s: float | None) -> None:
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    async with Swarm(config) as swarm:
        for i in range(config.count):
            e = swarm.endpoints(i)
            tcp = f"tcp:{e.tcp[0]}:{e.tcp[1]}" if e.tcp else "-"
            udp = (
                f"udp {e.udp_local[1]} -> {e.udp_remote[0]}:{e.udp_remote[1]}"
                if e.udp_local
                else "-"
            )
            print(f"vehicle {i} sysid {e.sysid} {config.flavour} {tcp} {udp}", flush=True)
        print(f"seed {config.seed}, speedup {config.speedup:g}", flush=True)
        if duration_s is None:
            await stop.wait()
        else:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), duration_s / config.speedup)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse printed the usage error (2) or the help (0)
        return exit_.code if isinstance(exit_.code, int) else 0
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    try:
        config = config_from_args(args)
        if args.duration is not None and not args.duration > 0:
            raise ConfigError("duration", f"must be > 0, got {args.duration}")
        asyncio.run(run(config, args.duration))
    except ConfigError as err:
        print(f"error: {' '.join(str(err).split())}", file=sys.stderr)
        return 2
    except OSError as err:
        print(f"error: {err.strerror or err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
