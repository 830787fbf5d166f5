"""sim_vehicle throughput: N vehicles at 10 Hz GLOBAL_POSITION_INT + 1 Hz HEARTBEAT in one process.

    python -m bench.sim_vehicle_bench                     # N = 10, 100, 500, 1000 (~2.5 minutes)
    python -m bench.sim_vehicle_bench --counts 1000 --window 30 --json out.json

For each N the emulator runs as its own process (``sim-vehicle --no-tcp --udp-out``), as in
deployment. This process is the ground station: it listens on one UDP port per MAVLink network
(250 system ids each), asks every vehicle for GLOBAL_POSITION_INT at 10 Hz with
MAV_CMD_SET_MESSAGE_INTERVAL, as a real GCS must (the ArduPilot flavour streams nothing else
unasked), waits until every vehicle streams, then counts for ``--window`` seconds every frame it
receives, parsed and CRC-checked by the project's codec. The emulator's CPU time over the same
window comes from /proc/<pid>/stat, so the figure includes its sockets, parsing and packing.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from bench.proc import cpu_seconds
from protocols.mavlink.codec import Packer
from protocols.mavlink.transport import UdpEndpoint
from sim_vehicle.config import MAX_VEHICLE_SYSID

MAV = mavlink2
GPI = MAV.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
RATE_HZ = 10.0


@dataclass(frozen=True)
class Result:
    vehicles: int
    window_s: float
    cpu_core_fraction: float  # emulator CPU time / wall time (1.0 = one core)
    gpi_hz_mean: float  # per vehicle
    gpi_hz_min: float
    heartbeat_hz_mean: float
    heartbeat_hz_min: float
    frames_per_s: float  # everything received, all vehicles
    bad_frames: int  # rejected by the codec on the receiving side


def free_port_block(n: int) -> int:
    """A base port with ``n`` consecutive free UDP ports (one per network)."""
    for base in range(23000, 60000, 97):
        socks = []
        try:
            for k in range(n):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no block of free UDP ports")


class GroundStation:
    def __init__(self) -> None:
        self.packer = Packer(255, 190)
        self.endpoints: list[UdpEndpoint] = []
        self.address: dict[tuple[int, int], tuple[str, int]] = {}  # (network, sysid) -> address
        self.counting = False
        self.counts: Counter[tuple[int, int, int]] = Counter()  # (network, sysid, msgid)
        self.frames = 0
        self.streaming: set[tuple[int, int]] = set()

    async def open(self, base_port: int, networks: int) -> None:
        for net in range(networks):
            endpoint = await UdpEndpoint.open(
                lambda peer, msgs, _now, net=net: self.received(net, peer, msgs),
                ("127.0.0.1", base_port + net),
                max_peers=MAX_VEHICLE_SYSID + 10,
                receive_buffer=8 << 20,
            )
            self.endpoints.append(endpoint)

    def received(self, net: int, peer, messages) -> None:
        for msg in messages:
            key = (net, msg.get_srcSystem())
            self.address[key] = peer.address
            msg_id = msg.get_msgId()
            if msg_id == GPI:
                self.streaming.add(key)
            if self.counting:
                self.counts[(*key, msg_id)] += 1
                self.frames += 1

    def request_streams(self) -> None:
        for (net, sysid), address in self.address.items():
            if (net, sysid) in self.streaming:
                continue
            cmd = MAV.MAVLink_command_long_message(
                sysid, 1, MAV.MAV_CMD_SET_MESSAGE_INTERVAL, 0, GPI, 1e6 / RATE_HZ, 0, 0, 0, 0, 0
            )
            self.endpoints[net].sendto(self.packer.pack(cmd), address)

    def bad_frames(self) -> int:
        return sum(e.counters().dropped for e in self.endpoints)

    def close(self) -> None:
        for e in self.endpoints:
            e.close()


async def measure(n: int, window_s: float, flavour: str) -> Result:
    networks = (n - 1) // MAX_VEHICLE_SYSID + 1
    base = free_port_block(networks)
    gcs = GroundStation()
    await gcs.open(base, networks)
    emulator = subprocess.Popen(
        [sys.executable, "-m", "sim_vehicle.cli", "--count", str(n), "--no-tcp",
         "--udp-out", f"127.0.0.1:{base}", "--boot-time", "0", "--flavour", flavour],
        stdout=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60.0
        while len(gcs.streaming) < n:
            if time.monotonic() > deadline:
                raise RuntimeError(f"only {len(gcs.streaming)} of {n} vehicles streaming")
            gcs.request_streams()
            await asyncio.sleep(0.5)
        await asyncio.sleep(2.0)  # let every stream settle into its rhythm
        cpu0, t0 = cpu_seconds(emulator.pid), time.monotonic()
        gcs.counting = True
        await asyncio.sleep(window_s)
        gcs.counting = False
        cpu1, t1 = cpu_seconds(emulator.pid), time.monotonic()
    finally:
        emulator.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            emulator.wait(10)
        gcs.close()
    wall = t1 - t0
    keys = [(k // MAX_VEHICLE_SYSID, k % MAX_VEHICLE_SYSID + 1) for k in range(n)]
    gpi = [gcs.counts[(*key, GPI)] / wall for key in keys]
    hb = [gcs.counts[(*key, MAV.MAVLINK_MSG_ID_HEARTBEAT)] / wall for key in keys]
    return Result(
        vehicles=n,
        window_s=round(wall, 2),
        cpu_core_fraction=round((cpu1 - cpu0) / wall, 3),
        gpi_hz_mean=round(sum(gpi) / n, 2),
        gpi_hz_min=round(min(gpi), 2),
        heartbeat_hz_mean=round(sum(hb) / n, 2),
        heartbeat_hz_min=round(min(hb), 2),
        frames_per_s=round(gcs.frames / wall),
        bad_frames=gcs.bad_frames(),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", type=int, nargs="+", default=[10, 100, 500, 1000])
    parser.add_argument("--window", type=float, default=20.0, help="seconds counted per N")
    parser.add_argument("--flavour", default="ardupilot", choices=("ardupilot", "px4"))
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args(argv)
    print(f"{os.cpu_count()} cores, {args.flavour} flavour, {args.window:g} s windows")
    header = "   N   CPU(core)  GPI Hz mean/min  HB Hz mean/min  frames/s  bad"
    print(header)
    results = []
    for n in args.counts:
        r = asyncio.run(measure(n, args.window, args.flavour))
        results.append(r)
        print(
            f"{r.vehicles:4d}   {r.cpu_core_fraction:8.3f}"
            f"   {r.gpi_hz_mean:6.2f} / {r.gpi_hz_min:5.2f}"
            f"   {r.heartbeat_hz_mean:5.2f} / {r.heartbeat_hz_min:4.2f}"
            f"   {r.frames_per_s:7d}  {r.bad_frames:3d}",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump([asdict(r) for r in results], f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
