"""Benchmark: MAVLink ingest (parse, route, update fleet state) against a plain mavutil loop.

    python -m bench.live_ingest [--vehicles 100] [--seconds 60] [--rate 30000] [--signed]

Traffic: what N vehicles send the service once it has asked (LOCAL_POSITION_NED 10 Hz;
GLOBAL_POSITION_INT, SYS_STATUS, EKF_STATUS_REPORT and EXTENDED_SYS_STATE 2 Hz; BATTERY_STATUS,
GPS_RAW_INT and HEARTBEAT 1 Hz), packed by pymavlink, one frame per datagram, each vehicle with
its own address. Two measurements, each on one core:

1. In memory (no kernel): ours feeds every datagram to the service's receive path as the event
   loop would (UdpEndpoint.datagram_received -> FrameParser per peer -> Router -> Fleet, with
   link statistics); mavutil reads the same frames with ``mavutil.mavlink_connection(file)`` and
   a ``recv_match()`` loop (its parser plus its per-message bookkeeping).
2. Over loopback UDP: a sender process paces the datagrams at ``--rate`` per second (below both
   capacities, so nothing is dropped) to ours on asyncio, then to
   ``mavutil.mavlink_connection("udpin:...")`` with ``recv_match(blocking=True)``; capacity =
   messages handled / receiver CPU seconds (idle waiting costs no CPU in either).
Target: ours ≥ 50 000 msg/s; the ratio to mavutil is reported for both. ``--signed``: every
frame is signed (MAVLink 2 signing) and both receivers check the signatures (ours with
signatures required, mavutil with the key set).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import pickle
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.vehicles.fleet import Fleet
from groundstation.vehicles.frames import MissionFrame
from groundstation.vehicles.network import Network
from protocols.mavlink.commands import CommandSender
from protocols.mavlink.link import UDP_RECEIVE_BUFFER, Endpoint, UdpServerLink
from protocols.mavlink.signing import LinkSigner, timestamp_at

MAV = mavlink2
ORIGIN = (-35.363262, 149.165237, 584.0)
KEY = bytes(range(32))


def traffic(vehicles: int, seconds: float, key: bytes | None) -> list[tuple[int, bytes]]:
    """(vehicle index, datagram) in send order: 10 ms slots, every vehicle's due messages."""
    packers = [MAV.MAVLink(None, i + 1, 1) for i in range(vehicles)]
    for mav in packers if key is not None else ():
        mav.signing.secret_key, mav.signing.sign_outgoing = key, True
        mav.signing.timestamp = timestamp_at(time.time())
    out: list[tuple[int, bytes]] = []
    for slot in range(int(seconds * 100)):
        t_ms = slot * 10
        for i, mav in enumerate(packers):
            phase = (t_ms + 10 * (i % 100)) % 1000  # spread the vehicles over the second
            lat, lon = int((ORIGIN[0] + 1e-5 * i) * 1e7), int(ORIGIN[1] * 1e7)
            msgs = []  # LOCAL 10 Hz; GLOBAL, SYS_STATUS, EKF, EXTENDED 2 Hz; the rest 1 Hz
            if phase % 100 == 0:
                msgs.append(MAV.MAVLink_local_position_ned_message(
                    t_ms, 1.1 * i, 0.0, -10.0, 0.1, -0.05, 0.0))  # fmt: skip
            if phase % 500 == 0:
                msgs.append(MAV.MAVLink_global_position_int_message(
                    t_ms, lat, lon, 594000, 10000, 10, -5, 0, 9000))  # fmt: skip
                msgs.append(MAV.MAVLink_sys_status_message(
                    1 << 28, 1 << 28, 1 << 28, 200, 12100, -1, 90, 0, 0, 0, 0, 0, 0))  # fmt: skip
                msgs.append(MAV.MAVLink_ekf_status_report_message(0x1F, 0.1, 0.1, 0.1, 0.1, 0.1))
                msgs.append(MAV.MAVLink_extended_sys_state_message(0, 2))
            if phase == 0:
                msgs.append(MAV.MAVLink_heartbeat_message(2, 3, 217, 4, 4, 3))
                msgs.append(MAV.MAVLink_battery_status_message(
                    0, 0, 0, 2500, [12100] + [65535] * 9, 500, -1, -1, 90))  # fmt: skip
                fix = (3, lat, lon, 594000, 80, 80, 0, 0, 10, 0, 300, 300, 0, 0)
                msgs.append(MAV.MAVLink_gps_raw_int_message(t_ms * 1000, *fix))
            out += [(i, m.pack(mav)) for m in msgs]
    return out


SENDER = """
import pickle, socket, sys, time
frames = pickle.load(open(sys.argv[1], "rb"))
port, vehicles, rate = int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4])
socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(vehicles)]
for s in socks:
    s.bind(("127.0.0.1", 0))
target = ("127.0.0.1", port)
chunk = max(1, int(rate / 100))
t0 = time.perf_counter()
for k in range(0, len(frames), chunk):
    delay = t0 + k / rate - time.perf_counter()
    if delay > 0:
        time.sleep(delay)
    for i, data in frames[k : k + chunk]:
        socks[i].sendto(data, target)
"""


def start_sender(frames_file: Path, port: int, vehicles: int, rate: float) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", SENDER, str(frames_file), str(port), str(vehicles), str(rate)]
    )


def new_network() -> Network:
    return Network(Fleet(MissionFrame(*ORIGIN, 10.0)), CommandSender(own_sysid=255))


def signing(key: bytes | None):
    """Our link's signing channel: signatures required (None: unsigned links)."""
    if key is None:
        return None
    return LinkSigner(key, require=True, timestamp=timestamp_at(time.time()) - 10**6).channel()


def receiver(network: Network):
    """What the live adapter gives a link: the network's input, then its events drained."""

    def on_messages(link, source, messages, now) -> None:
        network.on_messages(link, source, messages, now)
        network.events.drain()

    return on_messages


async def ours_in_memory(
    frames: list[tuple[int, bytes]], vehicles: int, key: bytes | None
) -> tuple[int, float]:
    network = new_network()
    link = UdpServerLink(Endpoint("udpin", "127.0.0.1", 0), receiver(network), signing=signing(key))
    await link.start()
    assert link.udp is not None
    receive = link.udp.datagram_received
    addresses = [("127.0.0.1", 40000 + i) for i in range(vehicles)]
    cpu0 = time.process_time()
    for i, data in frames:
        receive(data, addresses[i])
    cpu = time.process_time() - cpu0
    await link.close()
    return sum(s.frames_in for s in network.link_stats.values()), cpu


def mavutil_in_memory(
    frames: list[tuple[int, bytes]], workdir: Path, key: bytes | None
) -> tuple[int, float]:
    path = workdir / "traffic.mavlink"  # raw frames, no timestamps
    path.write_bytes(b"".join(data for _, data in frames))
    conn = mavutil.mavlink_connection(str(path), notimestamps=True, dialect="ardupilotmega")
    if key is not None:
        conn.mav.signing.secret_key = key
    handled, cpu0 = 0, time.process_time()
    while conn.recv_match() is not None:
        handled += 1
    cpu = time.process_time() - cpu0
    conn.close()
    return handled, cpu


async def ours(
    frames_file: Path, total: int, vehicles: int, rate: float, key: bytes | None
) -> tuple[int, float]:
    network = new_network()
    link = UdpServerLink(Endpoint("udpin", "127.0.0.1", 0), receiver(network), signing=signing(key))
    await link.start()
    assert link.udp is not None
    sender = start_sender(frames_file, link.local_address[1], vehicles, rate)
    loop = asyncio.get_running_loop()
    handled, cpu0, last_change = 0, time.process_time(), loop.time()
    while sender.poll() is None or loop.time() - last_change < 0.5:
        await asyncio.sleep(0.05)
        now_handled = sum(s.frames_in for s in network.link_stats.values())
        if now_handled != handled:
            handled, last_change = now_handled, loop.time()
            cpu = time.process_time()
        if handled >= total:
            break
    await link.close()
    sender.wait()
    return handled, cpu - cpu0


def plain_mavutil(
    frames_file: Path, total: int, vehicles: int, rate: float, key: bytes | None
) -> tuple[int, float]:
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", dialect="ardupilotmega")
    conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RECEIVE_BUFFER)
    if key is not None:
        conn.mav.signing.secret_key = key
    sender = start_sender(frames_file, port, vehicles, rate)
    handled, cpu0 = 0, time.process_time()
    cpu = cpu0
    while handled < total:
        msg = conn.recv_match(blocking=True, timeout=0.5)
        if msg is None:
            if sender.poll() is not None:
                break
            continue
        handled += 1
        cpu = time.process_time()
    sender.wait()
    conn.close()
    return handled, cpu - cpu0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=100)
    parser.add_argument("--seconds", type=float, default=60.0, help="of traffic (simulated)")
    parser.add_argument("--rate", type=float, default=30000.0, help="datagrams/s over UDP")
    parser.add_argument("--signed", action="store_true", help="MAVLink 2 signing on every frame")
    args = parser.parse_args()
    key = KEY if args.signed else None
    if key is not None:
        # mavutil starts on MAVLink 1 and swaps in a new MAVLink 2 parser, without the key, on
        # the first MAVLink 2 frame; MAVProxy sets this for the same reason.
        os.environ["MAVLINK20"] = "1"
    frames = traffic(args.vehicles, args.seconds, key)
    print(f"traffic: {len(frames)} datagrams from {args.vehicles} vehicles"
          f"{', signed' if key else ''}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "frames.pickle"
        path.write_bytes(pickle.dumps(frames))
        rows = [
            ("in memory", asyncio.run(ours_in_memory(frames, args.vehicles, key)),
             mavutil_in_memory(frames, Path(tmp), key)),
            (f"UDP at {args.rate:.0f}/s",
             asyncio.run(ours(path, len(frames), args.vehicles, args.rate, key)),
             plain_mavutil(path, len(frames), args.vehicles, args.rate, key)),
        ]  # fmt: skip
    print("path | ours handled | ours msg/s | mavutil handled | mavutil msg/s | ours/mavutil")
    for name, (n_ours, cpu_ours), (n_plain, cpu_plain) in rows:
        rate_ours, rate_plain = n_ours / cpu_ours, n_plain / cpu_plain
        print(f"{name} | {n_ours} | {rate_ours:,.0f} | {n_plain} | {rate_plain:,.0f} | "
              f"{rate_ours / rate_plain:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
