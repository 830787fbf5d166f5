"""Closest approach of every pair on the vehicles' own local estimates, from a run's tlog.

Reads RUN_DIR/telemetry.tlog (and RUN_DIR/scenario.toml for the mission origin and d_safe):
each vehicle's LOCAL_POSITION_NED placed through its own GPS_GLOBAL_ORIGIN, as the autopilots
themselves saw it (`groundstation.live.separation`), with heights above each vehicle's pad (the
verdict: exit status 0 if every pair that was up at once stayed at least d_safe apart, 1 if not)
and, for comparison, through the origins' AMSL altitudes.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR")
    parser.add_argument(
        "--above",
        type=float,
        default=1.0,
        metavar="M",
        help="a vehicle counts once it is this far above its pad (default 1 m)",
    )


def run(args: argparse.Namespace) -> int:
    from pymavlink import mavutil

    from groundstation.config.scenario import load_scenario
    from groundstation.live.separation import LocalTracks, closest_pair
    from groundstation.vehicles.frames import MissionFrame
    from protocols.tables import ConfigError

    scenario = load_scenario(args.run_dir / "scenario.toml")
    if scenario.mission is None:
        raise ConfigError("mission", "the run's scenario.toml has no [mission] section")
    m = scenario.mission
    d_safe_m = scenario.safety.d_safe * m.scale
    tracks = LocalTracks(MissionFrame(*m.origin, m.scale))
    log = mavutil.mavlink_connection(str(args.run_dir / "telemetry.tlog"))
    try:
        while (msg := log.recv_match()) is not None:
            tracks.add(msg._timestamp, msg)
    finally:
        log.close()
    verdicts = []
    for vertical, words in VIEWS:
        approaches = tracks.closest(vertical=vertical, above_m=args.above)
        print(f"{words}:")
        for (a, b), approach in sorted(approaches.items()):
            print(f"  vehicles {a} and {b}: {approach.distance_m:.2f} m at t = {approach.t:.1f} s")
        worst = closest_pair(approaches.values())
        if worst is None:
            print(f"  no two vehicles were more than {args.above:g} m up at once")
            continue
        a, b = worst.sysids
        kept = worst.distance_m >= d_safe_m
        verdicts.append(kept or vertical != "pad")
        print(f"  closest: {worst.distance_m:.2f} m (vehicles {a} and {b}, t = {worst.t:.1f} s),"
              f" d_safe {d_safe_m:g} m: {'kept' if kept else 'NOT KEPT'}")  # fmt: skip
    return 0 if all(verdicts) else 1


VIEWS = (
    ("pad", "on their local solutions, heights above each one's pad (as the ground station "
            "flies them)"),
    ("amsl", "placed through their GPS_GLOBAL_ORIGIN altitudes (AMSL)"),
)  # fmt: skip
