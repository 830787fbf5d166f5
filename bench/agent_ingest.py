"""One agent's CPU for hearing its neighbours: a callback per state vs ring channels per tick.

    python -m bench.agent_ingest                  # 28 neighbours at 10 Hz, 10 s per run
    python -m bench.agent_ingest --neighbours 28 --window 10 --repeat 2

A `groundstation bus-router`, a process publishing `--neighbours` states at 10 Hz (one client
session each, spread over the period, as bench/bus_bench.py), and in this process one agent-like
consumer: an asyncio loop with 9 cell subscriptions (one of them carries the states) that decodes
every state (`VehicleState.decode`). Two ways of getting them there:

- `callback`: Zenoh's default Python callback (its own thread per subscription) hands each
  state to the event loop with `loop.call_soon_threadsafe`;
- `ring`: each subscription is a `zenoh.handlers.RingChannel`, drained at the 10 Hz tick
  (what `groundstation agent` does).

CPU is this process's user + system time over the window (everything the agent's process pays
for receiving, Zenoh's threads included), as a fraction of one core.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import resource
import sys
import time

import zenoh

from bench.bus_bench import RATE_HZ
from bench.proc import bus_router
from protocols.bus import keys
from protocols.bus.config import BusConfig
from protocols.bus.payload import Phase, VehicleState
from protocols.bus.session import open_session

MISSION = "ingest"


def publish(router: str, count: int, seconds: float, sending) -> None:
    bus = BusConfig(mode="client", connect=(router,), multicast=False)
    sessions = [open_session(bus) for _ in range(count)]
    pubs = [s.declare_publisher(keys.state_key(MISSION, k + 1, (0, 0)))
            for k, s in enumerate(sessions)]  # fmt: skip
    sending.set()  # every session is up: the consumer's warm-up starts now
    period = 1.0 / RATE_HZ
    t0 = time.monotonic() + period
    seq = 0
    while time.monotonic() < t0 + seconds:
        for k, pub in enumerate(pubs):
            delay = t0 + (seq + k / count) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            pub.put(VehicleState(k + 1, 1, seq, time.time_ns(), Phase.COVERING, (1.0, 2.0, 3.0),
                                 (0.0, 0.0, 0.0)).encode())  # fmt: skip
        seq += 1
    for s in sessions:
        s.close()


async def consume(mode: str, router: str, warmup_s: float, window_s: float) -> tuple[float, float]:
    """(CPU cores, states received per second) over the window."""
    loop = asyncio.get_running_loop()
    session = open_session(BusConfig(mode="client", connect=(router,), multicast=False))
    received = [0]

    def on_state(data: bytes) -> None:
        VehicleState.decode(data)
        received[0] += 1

    subs = []
    for cell in keys.cells_around((0, 0)):
        expr = keys.cell_states(MISSION, cell)
        if mode == "callback":
            handler = lambda s: loop.call_soon_threadsafe(on_state, s.payload.to_bytes())  # noqa: E731
        else:
            handler = zenoh.handlers.RingChannel(1024)
        subs.append(session.declare_subscriber(expr, handler))
    await asyncio.sleep(warmup_s)
    if mode == "ring":  # what the warm-up left in the rings is not the window's
        for sub in subs:
            while sub.try_recv() is not None:
                pass
    r0, n0, t0 = resource.getrusage(resource.RUSAGE_SELF), received[0], time.monotonic()
    while time.monotonic() < t0 + window_s:
        await asyncio.sleep(1.0 / RATE_HZ)
        if mode == "ring":
            for sub in subs:
                while (sample := sub.try_recv()) is not None:
                    on_state(sample.payload.to_bytes())
    r1, elapsed = resource.getrusage(resource.RUSAGE_SELF), time.monotonic() - t0
    session.close()
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    return cpu / elapsed, (received[0] - n0) / elapsed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--neighbours", type=int, default=28, help="bus_bench's cells layout hears 28"
    )
    parser.add_argument("--window", type=float, default=10.0)
    parser.add_argument("--warmup", type=float, default=2.0)
    parser.add_argument("--repeat", type=int, default=2)
    args = parser.parse_args()
    with bus_router() as (endpoint, _):
        for _ in range(args.repeat):
            for mode in ("callback", "ring"):
                ctx = mp.get_context("spawn")
                sending = ctx.Event()
                seconds = args.warmup + args.window + 2
                pub = ctx.Process(
                    target=publish, args=(endpoint, args.neighbours, seconds, sending)
                )
                pub.start()
                if not sending.wait(timeout=60):
                    raise RuntimeError("the publisher did not start")
                cores, rate = asyncio.run(consume(mode, endpoint, args.warmup, args.window))
                pub.join()
                print(f"{mode:8s}: {rate:6.0f} states/s (of {args.neighbours * RATE_HZ:g}), "
                      f"agent process CPU {cores:.3f} cores ({1e6 * cores / rate:.0f} us per "
                      "state)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
