"""Fuzz campaign: bad input into the receive paths of the ground station and of the emulator,
the bus decoder and command queryable, and the scenario loader; with counters and memory.

    python -m bench.fuzz [--inputs 1000000] [--loader-inputs 20000] [--seed 1] [--only b e]
    python -m bench.fuzz --atheris a|b [--runs N | --seconds S]   (coverage-guided, see below)

Seeded generators (numpy, the seed printed), every target:
- (a) receive: datagrams -> FrameParser (one per source) -> Router -> Fleet, beside a reference
  fleet that gets only the valid traffic; every 2000 inputs both fleets' snapshots go through the
  control loop's tick, and the setpoints must be identical ("moved" counts those that are not).
- (b) emulator: bytes -> FrameParser per source -> `Vehicle.handle(msg, now)` -> replies packed,
  `Fleet.step()` between, both flavours, beside a reference rig fed only the valid ground-station
  traffic; every physics step the states must be identical ("moved") and the truth physically
  sane ("insane"): `bench.fuzz_emulator`.
- (c) bus: VehicleState.decode and the command payload's target_sysid on random and mutated
  payloads; only PayloadError / ValueError may come out.
- (d) loader: mutated scenario and mission files through `read_toml` + `parse_scenario`; only
  ConfigError (or tomllib's decode error, which `load_scenario` words as one) may come out.
- (e) command: queries (key and payload) through the command queryable's `_on_query` of the
  central service's bus bridge and of an agent, sans-I/O, beside reference twins fed only what a
  correct parse yields ("moved"); operator lines through `MissionService.operator`:
  `bench.fuzz_command`.

Coverage-guided (atheris, libFuzzer; `bench.fuzz_atheris`): targets (a) and (b), with the same
counts (uncaught, moved, insane, drops, RSS). (c), (d) and (e) are seeded generators only.

The inputs of (a): random bytes; valid frames mutated (bit flips, truncation, a length byte that
lies, v1/v2 marker swaps, a garbled signature block); CRC-valid frames whose fields lie (NaN and
±inf, latitudes over 90°, altitudes of ±1e9 m, jumps of kilometres, wrong target ids, sequence
jumps, unknown mode numbers, a valid vehicle's system id from another source); and the valid
traffic at 10× its rate. Those of (b) and (e) are in their modules' docstrings. Anything else
raised is an "uncaught exception" and is printed with its input.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import tomllib
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from bench.fuzz_command import fuzz_command
from bench.fuzz_emulator import fuzz_emulator
from bench.fuzz_inputs import mutated, rss_mb
from groundstation.config.scenario import load_scenario, parse_scenario, read_toml
from groundstation.live.loop import ControlLoop
from groundstation.vehicles.control import Mode
from groundstation.vehicles.frames import MissionFrame
from groundstation.vehicles.network import Network
from protocols.bus.payload import PayloadError, Phase, VehicleState
from protocols.bus.query import target_sysid
from protocols.mavlink.codec import FrameParser
from protocols.mavlink.link import Endpoint, UdpServerLink
from protocols.tables import ConfigError

MAV = mavlink2
SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "paper-live.toml"
VEHICLES = 5
BODIES = (b'{"sysid": 3}', b'{"sysid": -1}', b"[1]", b'{"x": 1}', b'{"sysid": 1e400}',
          b"\xff\xfe", b'{"sysid": "3"}', b'{"sysid": true}', b"", b"[" * 100_000)  # fmt: skip


class Traffic:
    """Valid telemetry of VEHICLES vehicles hovering over the mission origin, frame by frame."""

    def __init__(self, frame: MissionFrame) -> None:
        self.frame = frame
        self.mavs = [MAV.MAVLink(None, i + 1, 1) for i in range(VEHICLES)]
        self.t_ms = 0
        lat, lon, alt = frame.lat_deg, frame.lon_deg, frame.alt_m
        self.origin = (int(lat * 1e7), int(lon * 1e7), int(alt * 1000))

    def step(self) -> list[tuple[int, bytes]]:
        """(vehicle, frame) of one 100 ms slot."""
        self.t_ms += 100
        out = []
        for i, mav in enumerate(self.mavs):
            x, y = 5.0 * i, -3.0 * i
            msgs = [MAV.MAVLink_local_position_ned_message(self.t_ms, x, y, -10.0, 0, 0, 0)]
            if self.t_ms % 1000 == 0:
                lat, lon, alt = self.origin
                msgs += [
                    MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR,
                                                  MAV.MAV_AUTOPILOT_ARDUPILOTMEGA, 209, 4, 4, 3),
                    MAV.MAVLink_gps_global_origin_message(lat, lon, alt, 0),
                    MAV.MAVLink_home_position_message(lat, lon, alt, 0, 0, 0, [1, 0, 0, 0],
                                                      0, 0, 0),
                    MAV.MAVLink_extended_sys_state_message(0, MAV.MAV_LANDED_STATE_IN_AIR),
                ]  # fmt: skip
            for m in msgs:
                out.append((i, m.pack(mav)))
                mav.seq = (mav.seq + 1) & 0xFF  # msg.pack does not count: consecutive, as sent
        return out


def lying_frame(rng: np.random.Generator, traffic: Traffic) -> tuple[int, bytes]:
    """A CRC-valid frame from a valid vehicle's own source whose fields lie."""
    i = int(rng.integers(VEHICLES))
    mav = traffic.mavs[i]
    bad = [math.nan, math.inf, -math.inf, 1e9, -1e9, 3e4]
    kind = int(rng.integers(6))
    t = traffic.t_ms + int(rng.integers(1, 50))
    if kind == 0:
        v = [float(rng.choice(bad)) if rng.random() < 0.5 else 0.0 for _ in range(6)]
        msg = MAV.MAVLink_local_position_ned_message(t, *v)
    elif kind == 1:
        lat = int(rng.choice([91e7, -91e7, 2**31 - 1, -(2**31)]))
        msg = MAV.MAVLink_global_position_int_message(t, lat, int(rng.integers(-2**31, 2**31)),
                                                      int(rng.choice([10**9, -10**9, 0])),
                                                      10**6, 0, 0, 0, 0)  # fmt: skip
    elif kind == 2:  # a jump of kilometres in one period
        msg = MAV.MAVLink_local_position_ned_message(
            t, float(rng.uniform(2e3, 2e4)), 0, -10, 0, 0, 0
        )
    elif kind == 3:  # unknown mode numbers
        msg = MAV.MAVLink_heartbeat_message(MAV.MAV_TYPE_QUADROTOR, MAV.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                            209, int(rng.integers(100, 2**32)), 4, 3)  # fmt: skip
    elif kind == 4:  # wrong target ids
        msg = MAV.MAVLink_command_ack_message(
            int(rng.integers(0, 65535)),
            0,
            0,
            0,
            int(rng.integers(0, 256)),
            int(rng.integers(0, 256)),
        )
    else:  # an origin that moves in flight
        lat, lon, alt = traffic.origin
        msg = MAV.MAVLink_gps_global_origin_message(lat + int(rng.integers(1e4, 1e6)), lon, alt, 0)
    if rng.random() < 0.3:
        mav.seq = int(rng.integers(256))  # a sequence jump
    return i, msg.pack(mav)


def fuzz_receive(n: int, seed: int) -> dict:
    """(a) The ground station's receive path, checked against a reference fleet."""
    rng = np.random.default_rng(seed)
    scenario = load_scenario(SCENARIO)
    mission = scenario.mission
    assert mission is not None
    frame = MissionFrame(*mission.origin, mission.scale)
    nets = [Network.for_mission(frame, mission) for _ in range(2)]  # fuzzed, reference
    link = UdpServerLink(Endpoint("udpin", "127.0.0.1", 0), lambda *_: None)
    parsers = [{}, {}]
    loops = [ControlLoop(scenario.problem, scenario.safety, frame, period_s=mission.period_s)
             for _ in range(2)]  # fmt: skip
    traffic = Traffic(frame)
    stats = {"inputs": 0, "uncaught": 0, "moved": 0, "ticks_compared": 0}
    now = 0.0

    def deliver(k: int, source: object, data: bytes) -> None:
        parser = parsers[k].setdefault(source, FrameParser(datagram=True))
        messages = parser.feed(data, now)
        if messages:
            nets[k].on_messages(link, source, messages, now)

    def compare() -> None:
        snaps = [net.fleet.snapshot(now, range(1, VEHICLES + 1)) for net in nets]
        if not np.isfinite(snaps[1].pos_domain).all():
            return
        ticks = [loop.tick(s, Mode.COVER) for loop, s in zip(loops, snaps, strict=True)]
        stats["ticks_compared"] += 1
        if not np.array_equal(ticks[0].vel_ned, ticks[1].vel_ned):
            stats["moved"] += 1
            diff = np.abs(snaps[0].pos_domain - snaps[1].pos_domain).max(axis=1)
            print(f"  receive: setpoints differ at input {stats['inputs']}; position "
                  f"differences {diff}", file=sys.stderr)  # fmt: skip

    t0, rss0 = time.perf_counter(), rss_mb()
    while stats["inputs"] < n:
        now += 0.1
        for net in nets:
            net.drain_events()  # as the adapter does after every tick
        for i, data in traffic.step():
            for k in (0, 1):
                deliver(k, ("vehicle", i), data)
        for _ in range(200):
            stats["inputs"] += 1
            choice = rng.random()
            try:
                if choice < 0.25:
                    deliver(
                        0,
                        ("random", int(rng.integers(64))),
                        rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes(),
                    )
                elif choice < 0.55:
                    i, good = traffic.step()[int(rng.integers(VEHICLES))]
                    deliver(0, ("vehicle", int(rng.integers(VEHICLES))), mutated(rng, good))
                elif choice < 0.85:
                    i, data = lying_frame(rng, traffic)
                    deliver(0, ("vehicle", i), data)
                elif choice < 0.95:  # a valid vehicle's id from another source (spoof)
                    i, data = traffic.step()[int(rng.integers(VEHICLES))]
                    deliver(0, ("spoof", int(rng.integers(8))), data)
                else:  # valid traffic at 10x its rate, to both (it is valid)
                    for _ in range(10):
                        for i, data in traffic.step():
                            for k in (0, 1):
                                deliver(k, ("vehicle", i), data)
            except Exception as err:
                stats["uncaught"] += 1
                if stats["uncaught"] <= 3:
                    print(f"  receive: uncaught {type(err).__name__}: {err}", file=sys.stderr)
        if stats["inputs"] % 2000 < 200:
            compare()
    elapsed = time.perf_counter() - t0
    counters = {}
    for parser in parsers[0].values():
        for key, value in parser.counters.as_dict().items():
            counters[key] = counters.get(key, 0) + value
    fleet = nets[0].fleet
    drops = {"fleet_rejected": fleet.rejected, "fleet_ignored": fleet.ignored,
             "router_duplicates": nets[0].router.duplicates, **counters}  # fmt: skip
    return stats | {"per_s": stats["inputs"] / elapsed, "rss_mb": (rss0, rss_mb()), "drops": drops}


def fuzz_bus(n: int, seed: int) -> dict:
    """(c) The bus payload decoder and the command payload's target."""
    rng = np.random.default_rng(seed)
    good = VehicleState(3, 7, 1, 10**18, Phase.COVERING, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0)).encode()
    stats = {"inputs": 0, "uncaught": 0, "dropped": 0, "accepted": 0}

    class Payload:
        def __init__(self, data: bytes) -> None:
            self.data = data

        def to_bytes(self) -> bytes:
            return self.data

    t0, rss0 = time.perf_counter(), rss_mb()
    for _ in range(n):
        stats["inputs"] += 1
        r = rng.random()
        if r < 0.3:
            data = rng.integers(0, 256, int(rng.integers(0, 80)), dtype=np.uint8).tobytes()
        elif r < 0.8:
            data = mutated(rng, good)
        else:
            data = BODIES[int(rng.integers(len(BODIES)))]
        try:
            VehicleState.decode(data)
            stats["accepted"] += 1
        except PayloadError:
            stats["dropped"] += 1
        except Exception as err:
            stats["uncaught"] += 1
            print(
                f"  bus decode: uncaught {type(err).__name__}: {err} on {data!r}", file=sys.stderr
            )
        try:
            target_sysid(Payload(data))
        except ValueError:
            pass
        except Exception as err:
            stats["uncaught"] += 1
            print(
                f"  bus target: uncaught {type(err).__name__}: {err} on {data!r}", file=sys.stderr
            )
    elapsed = time.perf_counter() - t0
    return stats | {"per_s": n / elapsed, "rss_mb": (rss0, rss_mb())}


def fuzz_loader(n: int, seed: int) -> dict:
    """(d) Scenario and mission files, mutated character by character and value by value."""
    rng = np.random.default_rng(seed)
    text = SCENARIO.read_text()
    values = ["nan", "inf", "-1", "0", "1e400", '"x"', "[]", "[1, 2]", "true", "{}", "-0.0",
              "9999999999999999999999"]  # fmt: skip
    stats = {"inputs": 0, "uncaught": 0, "refused": 0, "accepted": 0}
    t0, rss0 = time.perf_counter(), rss_mb()
    for _ in range(n):
        stats["inputs"] += 1
        lines = text.splitlines()
        for _ in range(int(rng.integers(1, 4))):
            k = int(rng.integers(len(lines)))
            line = lines[k]
            if "=" in line and rng.random() < 0.7:
                key = line.split("=")[0]
                lines[k] = f"{key}= {rng.choice(values)}"
            elif line:
                j = int(rng.integers(len(line)))
                lines[k] = line[:j] + chr(int(rng.integers(32, 127))) + line[j + 1 :]
        try:
            parse_scenario(read_toml("\n".join(lines)), SCENARIO)
            stats["accepted"] += 1
        except (ConfigError, tomllib.TOMLDecodeError):
            stats["refused"] += 1
        except Exception as err:
            stats["uncaught"] += 1
            if stats["uncaught"] <= 5:
                print(f"  loader: uncaught {type(err).__name__}: {err}", file=sys.stderr)
    elapsed = time.perf_counter() - t0
    return stats | {"per_s": n / elapsed, "rss_mb": (rss0, rss_mb())}


TARGETS = {"a": ("(a) receive", fuzz_receive), "b": ("(b) emulator", fuzz_emulator),
           "c": ("(c) bus", fuzz_bus), "d": ("(d) loader", fuzz_loader),
           "e": ("(e) command", fuzz_command)}  # fmt: skip


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--inputs", type=int, default=1_000_000, help="per target but (d)")
    parser.add_argument("--loader-inputs", type=int, default=20_000, help="for target (d)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--only", nargs="+", choices=sorted(TARGETS), help="these targets")
    parser.add_argument("--atheris", choices=("a", "b"), help="coverage-guided, one target")
    parser.add_argument("--runs", type=int, default=100_000, help="atheris: inputs")
    parser.add_argument("--seconds", type=float, help="atheris: time instead of --runs")
    args = parser.parse_args()
    if args.atheris is not None:  # a process of its own: it instruments what it imports
        more = ["--runs", str(args.runs)]
        if args.seconds:
            more += ["--seconds", str(args.seconds)]
        os.execv(sys.executable, [sys.executable, "-m", "bench.fuzz_atheris", args.atheris, *more])
    print(f"seeded generators (not coverage-guided), seed {args.seed}", flush=True)
    failed = False
    for key in args.only or sorted(TARGETS):
        name, target = TARGETS[key]
        cpu0 = time.process_time()
        r = target(args.loader_inputs if key == "d" else args.inputs, args.seed)
        per_cpu_s = r["inputs"] / (time.process_time() - cpu0)  # the rate on a shared machine
        rss0, rss1 = r.pop("rss_mb")
        rest = ", ".join(
            f"{k} {v}" for k, v in r.items() if k not in ("inputs", "per_s", "uncaught")
        )
        print(f"{name}: {r['inputs']} inputs, {r['per_s']:.0f}/s ({per_cpu_s:.0f} per CPU "
              f"second), uncaught {r['uncaught']}, RSS {rss0:.0f} -> {rss1:.0f} MB; {rest}",
              flush=True)  # fmt: skip
        failed |= r["uncaught"] > 0 or r.get("moved", 0) > 0 or r.get("insane", 0) > 0
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
