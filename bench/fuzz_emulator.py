"""Target (b) of `bench.fuzz`: bad input into the emulator's receive path, against a reference.

The path is the one `sim_vehicle.server` wires, sans-I/O with the time passed in: bytes from a
source -> that source's `FrameParser` (datagrams as on the UDP radio network; some sources are
byte streams cut anywhere, as TCP) -> `Vehicle.handle(msg, now)` -> the replies packed by the
vehicle's `Packer` (as `Swarm.emit`), with `Fleet.step()` between (its telemetry packed too). The
link shaper is left out: without faults it passes everything.

Two rigs of three vehicles fly side by side from the same seed: the fuzzed one gets a ground
station's valid traffic plus the bad input, the reference only the valid traffic. The valid
traffic (`bench.fuzz_traffic.Gcs`) flies every vehicle in cycles (streams asked, mode, arm,
takeoff, setpoints at 10 Hz, parameters and services now and then, land or RTL), deciding from
the reference's state. After every physics step:

- "moved": the fuzzed rig's state (every body's position, velocity, yaw and commands, each
  vehicle's armed, mode, nav, home, failsafe, stream intervals and parameters) must equal the
  reference's, bit for bit, since every bad input is one the emulator must reject; a difference
  is printed with the bad input that preceded it, and both rigs start again;
- "insane": the fuzzed rig's truth must be physically sane: finite, not below the ground, no
  step longer than 40 m/s allows, and under thrust no axis faster than the larger of its limit
  and its previous speed (falling: not faster than the drag allows).

The bad input: random bytes (also on the ground station's own source) and random byte streams;
valid frames mutated (bit flips, truncation, a length byte that lies, v1/v2 marker swaps, a
garbled signature block); CRC-valid frames whose fields lie (`bench.fuzz_traffic.Liar`): NaN
and ±inf in used setpoint fields and command parameters, positions and altitudes of ±1e9 m,
speeds over 100 m/s, unsupported frames and type masks, latitudes over 90°, arm, takeoff,
set-mode, message-interval, PARAM_SET and MISSION_* commands with garbage parameters, unknown
mode numbers and commands, valid commands sent to another system or component, non-GCS
heartbeats; from the ground station's id or another, MAVLink 1 or 2, some with a garbage
signature block, with sequence jumps. Valid traffic at 10× its rate goes to both rigs. No
SETUP_SIGNING: the rig's links are unsigned (signing has its own tests).
"""

from __future__ import annotations

import sys
import time
import traceback
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from bench.fuzz_inputs import mutated, random_bytes, rss_mb
from bench.fuzz_traffic import ORIGIN, VEHICLES, Gcs, Liar
from protocols.mavlink.codec import FrameParser, MAVLinkMessage, Packer
from sim_vehicle.config import SwarmConfig
from sim_vehicle.fleet import Fleet
from sim_vehicle.vehicle import Vehicle

#: Bad inputs drawn per physics step (50 Hz): 2000 per simulated second.
DRAWS_PER_STEP = 40
#: Faster than anything a multicopter of the emulator can fly (m/s): a longer step is a teleport.
MAX_SPEED_M_S = 40.0
_FALL_SPEED_M_S = 33.0  # g / the fall drag (32.7 m/s)
_EPS = 1e-6
#: Simulated seconds the rigs fly before they start again from boot (a million inputs: 250 s
#: per flavour).
FLIGHTS_S = 300.0

# ----------------------------------------------------------------------------------- the path


class Rig:
    """A fleet behind one radio per vehicle, wired as `sim_vehicle.server` wires it."""

    def __init__(self, flavour: str, seed: int, *, pack: bool) -> None:
        config = SwarmConfig(count=VEHICLES, flavour=flavour, tcp_base=None,
                             udp_out=("127.0.0.1", 14550), boot_time_s=1.0, seed=seed,
                             origin=ORIGIN, spacing_m=10.0)  # fmt: skip
        self.fleet = Fleet(config, wait_for_client=False)
        self.packers = [Packer(v.sysid, v.compid) for v in self.fleet.vehicles]
        self.parsers: list[dict[object, FrameParser]] = [{} for _ in self.fleet.vehicles]
        self.pack = pack
        self.frames_out = 0

    @property
    def now(self) -> float:
        return self.fleet.time_s

    def feed(self, index: int, source: object, data: bytes, *, stream: bool = False) -> list:
        """Bytes from ``source`` to vehicle ``index``'s radio; returns the messages parsed."""
        parsers = self.parsers[index]
        parser = parsers.get(source)
        if parser is None:
            parser = parsers[source] = FrameParser(datagram=not stream)
        messages = parser.feed(data, self.now)
        for msg in messages:
            self.deliver_up(index, msg)
        return messages

    def deliver_up(self, index: int, msg: MAVLinkMessage) -> None:
        v = self.fleet.vehicles[index]
        replies = v.handle(msg, self.now)
        if replies:
            self.emit(v, replies)
        self.fleet.reschedule(v)

    def emit(self, v: Vehicle, messages: list[MAVLinkMessage]) -> None:
        if not self.pack:
            return
        packer = self.packers[v.index]
        for msg in messages:
            if packer.pack(msg) is not None:
                self.frames_out += 1

    def step(self) -> None:
        for v, messages in self.fleet.step():
            self.emit(v, messages)
        for index, parsers in enumerate(self.parsers):
            for parser in parsers.values():
                if not parser.datagram:
                    for msg in parser.flush_stale(self.now):
                        self.deliver_up(index, msg)

    def parser_counters(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for parsers in self.parsers:
            for parser in parsers.values():
                for key, value in parser.counters.as_dict().items():
                    total[key] = total.get(key, 0) + value
        return total

    def vehicle_counters(self) -> dict[str, int]:
        total: dict[str, int] = {}
        for v in self.fleet.vehicles:
            for key, value in v.counters.as_dict().items():
                if isinstance(value, dict):
                    for error, count in value.items():
                        total[f"setpoint_{error}"] = total.get(f"setpoint_{error}", 0) + count
                else:
                    total[key] = total.get(key, 0) + value
        total["unsendable"] = sum(p.unsendable for p in self.packers)
        return total


_DYN_FIELDS = ("pos_ned", "vel_ned", "yaw", "vel_sp", "pos_sp", "h_mode", "v_mode", "thrust",
               "yaw_sp", "yaw_rate_sp", "yaw_track", "speed_xy", "speed_up", "speed_down",
               "accel_xy", "accel_z")  # fmt: skip


def vehicle_state(v: Vehicle) -> dict[str, object]:
    return {"armed": v.armed, "mode": v.mode.name, "nav": v.nav.value, "home_set": v.home_set,
            "failsafe": v.failsafe, "streams": dict(v.streams.intervals),
            "params": {s.name: v.params[s.name] for s in v.params.specs}}  # fmt: skip


def differences(fuzzed: Rig, reference: Rig) -> list[str]:
    """What differs between the two rigs' states (empty: nothing)."""
    out = []
    a, b = fuzzed.fleet.dyn, reference.fleet.dyn
    for name in _DYN_FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        if not np.array_equal(x, y):
            out.append(f"dyn.{name}: {x.tolist()} vs {y.tolist()}")
    for va, vb in zip(fuzzed.fleet.vehicles, reference.fleet.vehicles, strict=True):
        sa, sb = vehicle_state(va), vehicle_state(vb)
        for key in sa:
            if sa[key] != sb[key]:
                out.append(f"vehicle {va.index} {key}: {sa[key]} vs {sb[key]}")
    return out


class Sanity:
    """Physical checks of one rig's truth from step to step."""

    def __init__(self, rig: Rig) -> None:
        dyn = rig.fleet.dyn
        self.pos, self.vel = dyn.pos_ned.copy(), dyn.vel_ned.copy()

    def check(self, rig: Rig) -> list[str]:
        dyn = rig.fleet.dyn
        pos, vel = dyn.pos_ned, dyn.vel_ned
        problems = []
        if not (np.isfinite(pos).all() and np.isfinite(vel).all() and np.isfinite(dyn.yaw).all()):
            problems.append("non-finite state")
        else:
            if (pos[:, 2] > _EPS).any():
                problems.append(f"below the ground: z {pos[:, 2].tolist()}")
            step = np.linalg.norm(pos - self.pos, axis=1)
            if (step > MAX_SPEED_M_S * dyn.dt_s + _EPS).any():
                problems.append(f"teleport: steps of {step.tolist()} m")
            on = dyn.thrust
            h, h0 = np.hypot(vel[:, 0], vel[:, 1]), np.hypot(self.vel[:, 0], self.vel[:, 1])
            vz, vz0 = vel[:, 2], self.vel[:, 2]
            over = on & (h > np.maximum(h0, dyn.speed_xy) + _EPS)
            over |= on & (vz > np.maximum(vz0, dyn.speed_down) + _EPS)
            over |= on & (-vz > np.maximum(-vz0, dyn.speed_up) + _EPS)
            speed, speed0 = np.linalg.norm(vel, axis=1), np.linalg.norm(self.vel, axis=1)
            over |= ~on & (speed > np.maximum(speed0, _FALL_SPEED_M_S) + _EPS)
            if over.any():
                problems.append(f"over the speed limits: {vel.tolist()}")
        self.pos, self.vel = pos.copy(), vel.copy()
        return problems


# ---------------------------------------------------------------------------------- campaign


@dataclass
class Tally:
    """What one flavour's run counted."""

    inputs: int = 0
    uncaught: int = 0
    moved: int = 0
    insane: int = 0
    steps_compared: int = 0
    restarts: int = 0
    garbage_accepted: int = 0  # frames the parser passed out of random or mutated bytes
    kinds: Counter = field(default_factory=Counter)
    vehicle: Counter = field(default_factory=Counter)
    parser: Counter = field(default_factory=Counter)
    frames_out: int = 0


def _report(what: str, tally: Tally, detail: str) -> None:
    if tally.uncaught + tally.moved + tally.insane <= 6:
        print(f"  emulator: {what} at input {tally.inputs}: {detail}", file=sys.stderr)


def run_flavour(flavour: str, n: int, seed: int, *, warmup_s: float = 0.0) -> Tally:
    """``n`` bad inputs into one flavour's rig (see the module docstring), after ``warmup_s``
    simulated seconds of valid traffic alone (a short run then starts with vehicles airborne)."""
    rng = np.random.default_rng([seed, 0 if flavour == "ardupilot" else 1])
    tally = Tally()

    def fresh() -> tuple[Rig, Rig, Gcs, Liar, Sanity]:
        rig_seed = seed + tally.restarts
        fuzzed, reference = (Rig(flavour, rig_seed, pack=p) for p in (True, False))
        return fuzzed, reference, Gcs(rng, flavour), Liar(rng, flavour), Sanity(fuzzed)

    def retire(fuzzed: Rig) -> None:
        tally.vehicle.update(fuzzed.vehicle_counters())
        tally.parser.update(fuzzed.parser_counters())
        tally.frames_out += fuzzed.frames_out

    fuzzed, reference, gcs, liar, sanity = fresh()
    for _ in range(round(warmup_s * 50)):
        for index, data in gcs.step(reference):
            for rig in (fuzzed, reference):
                rig.feed(index, "gcs", data)
        for rig in (fuzzed, reference):
            rig.step()
    sanity = Sanity(fuzzed)
    sysids = [v.sysid for v in fuzzed.fleet.vehicles]
    recent: list[list[tuple[str, bytes]]] = [[] for _ in range(VEHICLES)]
    while tally.inputs < n:
        broken = None
        try:
            for index, data in gcs.step(reference):
                for rig in (fuzzed, reference):
                    rig.feed(index, "gcs", data)
        except Exception as err:
            tally.uncaught += 1
            broken = f"uncaught in valid traffic: {type(err).__name__}: {err}"
        for _ in range(DRAWS_PER_STEP):
            if broken is not None:
                break
            tally.inputs += 1
            i = int(rng.integers(VEHICLES))
            r = rng.random()
            kind, data = "", b""
            try:
                if r < 0.15:
                    kind, data = "random", random_bytes(rng)
                    source = "gcs" if rng.random() < 0.3 else ("udp", int(rng.integers(16)))
                    tally.garbage_accepted += len(fuzzed.feed(i, source, data))
                elif r < 0.20:
                    kind, data = "random_stream", random_bytes(rng, 120)
                    source = ("tcp", int(rng.integers(4)))
                    tally.garbage_accepted += len(fuzzed.feed(i, source, data, stream=True))
                elif r < 0.45 and gcs.plans[i].recent:
                    pool = gcs.plans[i].recent
                    kind = "mutated"
                    data = mutated(rng, pool[int(rng.integers(len(pool)))])
                    tally.garbage_accepted += len(fuzzed.feed(i, "gcs", data))
                elif r < 0.93:
                    kind, data = liar.frame(sysids[i], [s for s in sysids if s != sysids[i]])
                    source = "gcs" if rng.random() < 0.7 else ("udp", int(rng.integers(16)))
                    fuzzed.feed(i, source, data)
                else:
                    kind = "burst"
                    for data in gcs.burst(reference, i):
                        for rig in (fuzzed, reference):
                            rig.feed(i, "gcs", data)
                tally.kinds[kind] += 1
                recent[i].append((kind, data))
            except Exception as err:
                tally.uncaught += 1
                broken = f"uncaught {type(err).__name__}: {err} on {kind} {data.hex()}"
                if tally.uncaught <= 3:
                    traceback.print_exc(limit=4, file=sys.stderr)
        if broken is None:
            try:
                fuzzed.step()
                reference.step()
            except Exception as err:
                tally.uncaught += 1
                broken = f"uncaught in step: {type(err).__name__}: {err}"
        if broken is None:
            tally.steps_compared += 1
            problems = sanity.check(fuzzed)
            if problems:
                tally.insane += 1
                broken = "insane: " + "; ".join(problems)
            else:
                diff = differences(fuzzed, reference)
                if diff:
                    tally.moved += 1
                    broken = "moved: " + "; ".join(diff[:4])
        if broken is not None:
            _report(flavour, tally, broken)
            for index, inputs in enumerate(recent):
                for kind, data in inputs if tally.moved + tally.insane <= 3 else ():
                    parsed = FrameParser(datagram=True).feed(data, 0.0)
                    if parsed:
                        print(f"    to vehicle {index}: {kind} {parsed[0]}", file=sys.stderr)
            retire(fuzzed)
            tally.restarts += 1
            fuzzed, reference, gcs, liar, sanity = fresh()
        elif fuzzed.now >= FLIGHTS_S:  # batteries run low after about 11 minutes
            retire(fuzzed)
            fuzzed, reference, gcs, liar, sanity = fresh()
        for inputs in recent:
            inputs.clear()
    retire(fuzzed)
    return tally


def fuzz_emulator(n: int, seed: int) -> dict:
    """(b) ``n`` bad inputs into the emulator's receive path, half per flavour."""
    t0, rss0 = time.perf_counter(), rss_mb()
    tallies = {f: run_flavour(f, n // 2 if f == "ardupilot" else n - n // 2, seed)
               for f in ("ardupilot", "px4")}  # fmt: skip
    elapsed = time.perf_counter() - t0
    out = {"inputs": 0, "uncaught": 0, "moved": 0, "insane": 0, "steps_compared": 0,
           "restarts": 0, "garbage_accepted": 0}  # fmt: skip
    vehicle: Counter = Counter()
    parser: Counter = Counter()
    for tally in tallies.values():
        for key in out:
            out[key] += getattr(tally, key)
        vehicle.update(tally.vehicle)
        parser.update(tally.parser)
    return out | {
        "per_s": out["inputs"] / elapsed,
        "rss_mb": (rss0, rss_mb()),
        "drops": {"vehicle": dict(vehicle), "parser": dict(parser)},
        "flavours": {f: {"inputs": t.inputs, "moved": t.moved, "insane": t.insane,
                         "uncaught": t.uncaught, "kinds": dict(t.kinds),
                         "sim_s": t.steps_compared / 50.0} for f, t in tallies.items()},
    }  # fmt: skip
