"""Coverage-guided fuzzing of targets (a) and (b) with atheris (libFuzzer), counting what the
seeded campaign counts: uncaught exceptions, "moved", "insane", the drop counters, RSS.

    python -m bench.fuzz --atheris a|b [--runs 100000 | --seconds 600]
    python -m bench.fuzz_atheris a|b [--runs 100000 | --seconds 600]    (the same)

The ground station, the emulator (not its vectorised physics), the protocols and pymavlink are
instrumented as they are imported (`atheris.instrument_imports`), so libFuzzer's mutations are
guided by the branches they reach. Each input follows one slot of valid traffic (100 ms in (a),
one 20 ms physics step in (b)), and the state is kept from input to input, as a link's is. Which
inputs a check can judge:

- (a) receive: the input is a sequence of datagrams (a length byte, a source byte, the bytes).
  Those from a source byte >= 128 come from an address no vehicle uses, into a `Network` beside
  a reference fed only the valid traffic of five vehicles: their snapshots must stay identical
  ("moved"). Those from a vehicle's own source go to a third network, whose snapshot must stay
  finite or unknown (NaN), never infinite ("insane"): a vehicle may lie about itself in ways
  nobody can tell. With bit 6 of the source byte set the datagram is a frame of a message the
  fleet reads, its fields the fuzzer's bytes, its CRC right, from a vehicle's id (so the foreign
  ones are spoofs), else raw bytes.
- (b) emulator (flavour: FUZZ_FLAVOUR, ardupilot or px4): the input, read with atheris's
  `FuzzedDataProvider`, is one to eight frames, each for one of the three vehicles: raw bytes
  (the CRC has to be right to get through), or a frame of a message the vehicle handles with the
  fuzzer's bytes as its fields and a correct CRC. Raw bytes, and those frames sent to another
  system or component, go into the fuzzed rig of `bench.fuzz_emulator` beside its reference
  ("moved", and "insane" on its truth); the frames addressed to the vehicle go to a third rig,
  checked for sanity and replies that pack only, since the fuzzer may write any valid command. A
  raw datagram that parses (a forged CRC) is counted in garbage_accepted and the compared rigs
  start again; all rigs start again from boot every `FLIGHT_INPUTS` inputs.
"""

from __future__ import annotations

import argparse
import os
import struct
import sys
import time
from collections import Counter

import atheris
import numpy as np

# What libFuzzer's coverage sees: the project's packages and pymavlink, instrumented as they are
# imported (this module runs in a process of its own, `bench.fuzz --atheris` starts it). Not the
# vectorised physics: atheris's comparison hooks keep the numpy arrays its comparisons make (the
# process grew 5 MB per 1000 inputs of (b)), and its branches are not the receive path's.
with atheris.instrument_imports(include=["protocols", "sim_vehicle", "groundstation",
                                         "pymavlink"],
                                exclude=["sim_vehicle.dynamics", "sim_vehicle.snapshot",
                                         "sim_vehicle.sensors"]):  # fmt: skip
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    from bench.fuzz import SCENARIO, VEHICLES, Traffic
    from bench.fuzz_emulator import Gcs, Rig, Sanity, differences
    from bench.fuzz_inputs import rss_mb
    from groundstation.config.scenario import load_scenario
    from groundstation.vehicles.frames import MissionFrame
    from groundstation.vehicles.network import Network
    from protocols.mavlink.codec import FrameParser
    from protocols.mavlink.link import Endpoint, UdpServerLink

MAV = mavlink2
#: Messages the emulator's vehicles handle: the structured frames of (b) are one of these.
HANDLED = (
    MAV.MAVLINK_MSG_ID_HEARTBEAT, MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
    MAV.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT, MAV.MAVLINK_MSG_ID_SET_MODE,
    MAV.MAVLINK_MSG_ID_COMMAND_LONG, MAV.MAVLINK_MSG_ID_COMMAND_INT,
    MAV.MAVLINK_MSG_ID_PARAM_REQUEST_LIST, MAV.MAVLINK_MSG_ID_PARAM_REQUEST_READ,
    MAV.MAVLINK_MSG_ID_PARAM_SET, MAV.MAVLINK_MSG_ID_MISSION_REQUEST_LIST,
    MAV.MAVLINK_MSG_ID_MISSION_COUNT, MAV.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
    MAV.MAVLINK_MSG_ID_MISSION_REQUEST_INT, MAV.MAVLINK_MSG_ID_MISSION_REQUEST,
    MAV.MAVLINK_MSG_ID_REQUEST_DATA_STREAM, MAV.MAVLINK_MSG_ID_TIMESYNC, MAV.MAVLINK_MSG_ID_PING,
)  # fmt: skip


#: Messages the ground station's fleet reads: the structured frames of (a) are one of these.
FLEET_READS = (
    MAV.MAVLINK_MSG_ID_HEARTBEAT, MAV.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, MAV.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    MAV.MAVLINK_MSG_ID_HOME_POSITION, MAV.MAVLINK_MSG_ID_GPS_RAW_INT,
    MAV.MAVLINK_MSG_ID_SYS_STATUS, MAV.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    MAV.MAVLINK_MSG_ID_ESTIMATOR_STATUS, MAV.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    MAV.MAVLINK_MSG_ID_BATTERY_STATUS, MAV.MAVLINK_MSG_ID_STATUSTEXT,
    MAV.MAVLINK_MSG_ID_PARAM_VALUE, MAV.MAVLINK_MSG_ID_COMMAND_ACK,
)  # fmt: skip


#: (b) starts its rigs again from boot after this many inputs (20 ms each: 4 simulated minutes).
FLIGHT_INPUTS = 12_000


def datagrams(data: bytes) -> list[tuple[int, bytes]]:
    """(source byte, datagram) pairs: each is a length byte, a source byte and that many bytes."""
    out, k = [], 0
    while k + 2 <= len(data) and len(out) < 16:
        n, source = data[k], data[k + 1]
        out.append((source, data[k + 2 : k + 2 + n]))
        k += 2 + n
    return out


class Counts:
    def __init__(self, target: str, runs: int, seconds: float | None) -> None:
        self.target, self.runs, self.seconds = target, runs, seconds
        self.inputs = self.uncaught = self.moved = self.insane = self.garbage_accepted = 0
        self.restarts = 0
        self.t0, self.rss0 = time.perf_counter(), rss_mb()
        self.last_print = self.t0

    def problem(self, what: str, data: bytes) -> None:
        if self.uncaught + self.moved + self.insane <= 5:
            print(f"  atheris {self.target}: {what} on {data.hex()}", file=sys.stderr, flush=True)

    def tick(self, drops: dict) -> None:
        """After each input: a summary now and then, and the end of the run."""
        now = time.perf_counter()
        done = self.inputs >= self.runs if self.seconds is None else now - self.t0 >= self.seconds
        if done or now - self.last_print >= 30.0:
            self.last_print = now
            rate = self.inputs / (now - self.t0)
            print(f"atheris ({self.target}): {self.inputs} inputs, {rate:.0f}/s, uncaught "
                  f"{self.uncaught}, moved {self.moved}, insane {self.insane}, garbage_accepted "
                  f"{self.garbage_accepted}, restarts {self.restarts}, RSS {self.rss0:.0f} -> "
                  f"{rss_mb():.0f} MB; drops {drops}", flush=True)  # fmt: skip
        if done:  # libFuzzer's own exit skips Python's: leave here, with the verdict
            os._exit(1 if self.uncaught or self.moved or self.insane else 0)


def receive_target(counts: Counts):
    """(a): the ground station's receive path."""
    mission = load_scenario(SCENARIO).mission
    assert mission is not None
    frame = MissionFrame(*mission.origin, mission.scale)
    nets: list[Network] = []  # fuzzed, reference, own
    link = UdpServerLink(Endpoint("udpin", "127.0.0.1", 0), lambda *_: None)
    parsers: list[dict] = []
    traffic = Traffic(frame)
    retired: Counter = Counter()
    sysids = range(1, VEHICLES + 1)
    clock = [0.0]

    def deliver(k: int, source: object, data: bytes) -> None:
        parser = parsers[k].setdefault(source, FrameParser(datagram=True))
        messages = parser.feed(data, clock[0])
        if messages:
            nets[k].on_messages(link, source, messages, clock[0])

    def drops() -> dict:
        total: Counter = Counter(retired)
        for k in (0, 2):
            for parser in parsers[k].values():
                total.update(parser.counters.as_dict())
            total["fleet_rejected"] += nets[k].fleet.rejected
            total["router_duplicates"] += nets[k].router.duplicates
        return dict(total)

    def valid_slot() -> None:
        clock[0] += 0.1
        for net in nets:
            net.drain_events()
        for i, frame_bytes in traffic.step():
            for k in range(3):
                deliver(k, ("vehicle", i), frame_bytes)

    def fresh() -> None:
        if nets:
            retired.update(drops())
        nets[:] = [Network.for_mission(frame, mission) for _ in range(3)]
        parsers[:] = [{}, {}, {}]
        for _ in range(10):  # a second of valid traffic: every vehicle heard and placed
            valid_slot()

    fresh()

    def one(data: bytes) -> None:
        counts.inputs += 1
        try:
            valid_slot()
            for source, datagram in datagrams(data):
                if source & 0x40 and datagram:  # a CRC-valid frame of a message the fleet reads
                    msg_id = FLEET_READS[datagram[0] % len(FLEET_READS)]
                    datagram = frame_of(msg_id, datagram[1:], sysid=1 + source % VEHICLES, compid=1)
                if source >= 128:  # spoofs a vehicle's id: the router must drop it
                    deliver(0, ("foreign", source), datagram)
                else:
                    deliver(2, ("vehicle", source % VEHICLES), datagram)
            a, b, own = (net.fleet.snapshot(clock[0], sysids) for net in nets)
        except Exception as err:
            counts.uncaught += 1
            counts.problem(f"uncaught {type(err).__name__}: {err}", data)
            counts.restarts += 1
            fresh()
        else:
            fields = ("pos_domain", "position_age_s", "vel_domain", "airborne", "sigma_m",
                      "drift_domain", "drift_spread_m_s")  # fmt: skip
            if any(not np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
                   for f in fields):  # fmt: skip
                counts.moved += 1
                counts.problem("moved: a foreign source changed the fleet", data)
                counts.restarts += 1
                fresh()
            pos = own.pos_domain
            rows_mixed = np.isnan(pos).any(axis=1) != np.isnan(pos).all(axis=1)
            if np.isinf(pos).any() or rows_mixed.any() or np.isinf(own.vel_domain).any():
                counts.insane += 1
                counts.problem(f"insane: {pos.tolist()}", data)
        counts.tick(drops())

    return one


def emulator_target(counts: Counts, flavour: str):
    """(b): the emulator's receive path (one flavour per run)."""
    rng = np.random.default_rng(1)
    state: dict = {}

    def fresh() -> None:
        state["fuzzed"], state["reference"] = (
            Rig(flavour, 1, pack=True),
            Rig(flavour, 1, pack=False),
        )
        state["gcs"], state["sanity"] = Gcs(rng, flavour), Sanity(state["fuzzed"])

    fresh()
    own: dict = {}

    def fresh_own() -> None:
        own["rig"] = Rig(flavour, 2, pack=True)
        own["gcs"], own["sanity"] = Gcs(np.random.default_rng(2), flavour), Sanity(own["rig"])

    fresh_own()
    retired: Counter = Counter()
    packers = {sysid: MAV.MAVLink(None, sysid, 190) for sysid in (255, 17)}

    def structured(fdp: atheris.FuzzedDataProvider, sysid: int, wrong: bool) -> bytes:
        """A frame of a handled message whose fields are the fuzzer's bytes, CRC right, sent to
        ``sysid``'s autopilot, or (``wrong``) to another system or component."""
        msg_id = HANDLED[fdp.ConsumeIntInRange(0, len(HANDLED) - 1)]
        size = mavlink2.mavlink_map[msg_id].unpacker.size
        parsed = FrameParser(datagram=True).feed(frame_of(msg_id, fdp.ConsumeBytes(size)), 0.0)
        if not parsed or not hasattr(parsed[0], "target_system"):
            return b""  # a field pymavlink cannot decode, or nothing to address
        msg = parsed[0]
        if not wrong:
            msg.target_system = sysid
            if hasattr(msg, "target_component"):
                msg.target_component = 1
        elif fdp.ConsumeBool() or not hasattr(msg, "target_component"):
            msg.target_system = (sysid + fdp.ConsumeIntInRange(1, 254)) % 256 or 7
        else:
            msg.target_system = sysid
            msg.target_component = fdp.ConsumeIntInRange(2, 255)
        mav = packers[255 if fdp.ConsumeBool() else 17]
        v1 = fdp.ConsumeBool() and msg_id <= 255
        return bytes(msg.pack(mav, force_mavlink1=v1))

    def drops() -> dict:
        total = Counter(retired)
        for rig in (state["fuzzed"], own["rig"]):
            total.update(rig.vehicle_counters())
            total.update(rig.parser_counters())
        return dict(total)

    def one(data: bytes) -> None:
        counts.inputs += 1
        fuzzed, reference, mine = state["fuzzed"], state["reference"], own["rig"]
        fdp = atheris.FuzzedDataProvider(data)
        broken = None
        try:
            for rig, gcs in ((reference, state["gcs"]), (mine, own["gcs"])):
                for index, frame_bytes in gcs.step(rig):
                    if rig is reference:
                        fuzzed.feed(index, "gcs", frame_bytes)
                    rig.feed(index, "gcs", frame_bytes)
            for _ in range(fdp.ConsumeIntInRange(1, 8)):
                index = fdp.ConsumeIntInRange(0, 2)
                sysid = fuzzed.fleet.vehicles[index].sysid
                if fdp.ConsumeBool():  # structured
                    wrong = fdp.ConsumeBool()
                    frame_bytes = structured(fdp, sysid, wrong)
                    if frame_bytes:
                        (fuzzed if wrong else mine).feed(index, "gcs", frame_bytes)
                else:
                    raw = fdp.ConsumeBytes(fdp.ConsumeIntInRange(0, 280))
                    accepted = fuzzed.feed(index, ("udp", fdp.ConsumeIntInRange(0, 3)), raw)
                    if accepted:
                        counts.garbage_accepted += len(accepted)
                        broken = "restart"
            for rig in (fuzzed, reference, mine):
                rig.step()
        except Exception as err:
            counts.uncaught += 1
            counts.problem(f"uncaught {type(err).__name__}: {err}", data)
            broken = "restart"
        if broken is None:
            for rig, sanity in ((fuzzed, state["sanity"]), (mine, own["sanity"])):
                problems = sanity.check(rig)
                if problems:
                    counts.insane += 1
                    counts.problem("insane: " + "; ".join(problems), data)
                    broken = "restart"
            diff = differences(fuzzed, reference)
            if diff:
                counts.moved += 1
                counts.problem("moved: " + "; ".join(diff[:3]), data)
                broken = "restart"
        if broken is not None or counts.inputs % FLIGHT_INPUTS == 0:
            # (the batteries run low after about 11 simulated minutes: from boot again)
            for rig in (fuzzed, mine):
                retired.update(rig.vehicle_counters())
                retired.update(rig.parser_counters())
            counts.restarts += broken is not None
            fresh()
            fresh_own()
        counts.tick(drops())

    return one


def frame_of(msg_id: int, payload: bytes, sysid: int = 255, compid: int = 190) -> bytes:
    """A MAVLink 2 frame of ``payload`` (the fields as on the wire) with a correct CRC."""
    header = struct.pack("<BBBBBBBHB", MAV.PROTOCOL_MARKER_V2, len(payload), 0, 0, 0, sysid,
                         compid, msg_id & 0xFFFF, msg_id >> 16)  # fmt: skip
    crc = MAV.x25crc(header[1:] + payload)
    crc.accumulate(bytes([mavlink2.mavlink_map[msg_id].crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def run(target: str, runs: int, seconds: float | None) -> int:
    counts = Counts(target, runs, seconds)
    if target == "a":
        one = receive_target(counts)
    else:
        flavour = os.environ.get("FUZZ_FLAVOUR", "ardupilot")
        counts.target = f"b, {flavour}"
        one = emulator_target(counts, flavour)
    what = f"{runs} runs" if seconds is None else f"{seconds:g} s"
    print(f"atheris ({counts.target}): coverage-guided, {what}", flush=True)
    counts.t0 = counts.last_print = time.perf_counter()
    atheris.Setup([sys.argv[0], "-runs=2000000000", "-max_len=1024", "-rss_limit_mb=4096"], one)
    atheris.Fuzz()
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("target", choices=("a", "b"))
    parser.add_argument("--runs", type=int, default=100_000)
    parser.add_argument("--seconds", type=float)
    args = parser.parse_args()
    return run(args.target, args.runs, args.seconds)


if __name__ == "__main__":
    raise SystemExit(main())
