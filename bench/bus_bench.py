"""State propagation over Zenoh on loopback: N agents at 10 Hz, latency percentiles and CPU.

    python -m bench.bus_bench                        # 100 agents, cells, then everyone-hears-all
    python -m bench.bus_bench --agents 100 --window 30 --layouts cells --json out.json

Setup (as deployed, scaled down to one machine): one `groundstation bus-router` process and
`--procs` worker processes hosting the agents, each agent with its own Zenoh session in client
mode (as one agent process per vehicle would have). Agents sit on a square grid (`--spacing`
metres apart) and each publishes its 63-byte `VehicleState` at 10 Hz on its cell key, stamped with
`time.time_ns()` just before `put`; publications are spread evenly over the period. Each agent
subscribes to what it needs:

- `cells`: the 3 × 3 cells (of `--cell` metres) around its own, as `groundstation agent` does;
- `all`: every state of the mission (what an agent would do without spatial keys).

Agents consume their states as `groundstation agent` does: each subscription is a Zenoh ring
channel, drained once per period right after the agent's own publication (its tick), and every
state is decoded and validated (`VehicleState.decode`, as the neighbour table does). Two
latencies, both `time.time_ns()` minus the stamp (one clock, one machine):

- propagation, measured by probe agents (every `--probe-every`-th; default 10 %): their
  subscriptions are callbacks run on Zenoh's receiving thread (`indirect=False`), so they time
  the arrival in the receiving process, under the load of all the others;
- age at use, at the drain of every other agent: propagation plus the wait for the tick (up to
  a period).

After `--warmup` seconds, each worker counts for `--window` seconds; deliveries are compared with
what the subscriptions imply (loss). CPU is process time (user + system, from
`resource.getrusage` in the workers and /proc/<pid>/stat for the router) over the window, as a
fraction of one core.
"""

from __future__ import annotations

import argparse
import array
import gc
import json
import math
import multiprocessing as mp
import os
import resource
import sys
import threading
import time
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from bench.proc import bus_router, cpu_seconds

RATE_HZ = 10.0


@dataclass(frozen=True)
class Result:
    layout: str
    agents: int
    procs: int
    window_s: float
    received: int
    expected: int
    per_agent_hz: float  # states received per agent per second
    p50_ms: float  # propagation (the probes')
    p99_ms: float
    p999_ms: float
    max_ms: float
    age_p50_ms: float  # age at use (the drains')
    age_p99_ms: float
    workers_cpu_cores: float  # sum over workers of CPU time / wall time
    router_cpu_cores: float
    cpu_us_per_delivery: float  # all processes' CPU per delivered state
    publish_lag_p99_ms: float  # how late the publishers were against their schedule


def grid(n: int, spacing_m: float) -> np.ndarray:
    side = math.ceil(math.sqrt(n))
    k = np.arange(n)
    return np.column_stack([(k % side) * spacing_m, (k // side) * spacing_m, np.full(n, 10.0)])


def expected_senders(pos: np.ndarray, cell_m: float, layout: str) -> np.ndarray:
    """For each agent, how many other agents' states its subscriptions bring."""
    from protocols.bus import keys

    cells = [keys.cell_of(x, y, cell_m) for x, y, _ in pos]
    if layout == "all":
        return np.full(len(pos), len(pos) - 1)
    out = []
    for i, c in enumerate(cells):
        block = set(keys.cells_around(c))
        out.append(sum(1 for j, cj in enumerate(cells) if j != i and cj in block))
    return np.array(out)


def worker(
    indices: list[int],
    pos: np.ndarray,
    args: dict,
    ready: mp.Barrier,
    done: mp.Barrier,
    out: mp.Queue,
) -> None:
    """Host some agents: one session each, their subscriptions, and their 10 Hz publications."""
    import zenoh

    from protocols.bus import keys
    from protocols.bus.config import BusConfig
    from protocols.bus.payload import Phase, VehicleState
    from protocols.bus.session import open_session

    mission, cell_m, layout = args["mission"], args["cell_m"], args["layout"]
    bus = BusConfig(mode="client", connect=(args["router"],), multicast=False)
    lock = threading.Lock()
    # array('q'), not lists: the collector would walk a list of millions of ints at every full
    # collection (py-spy showed 20 % of the workers' time in gc_collect_main).
    latencies = array.array("q")  # probes: arrival − stamp
    ages = array.array("q")  # the others: drain − stamp
    after = [0]  # the others: received after the window (no age)
    window = [0, 0]  # stamps of the measured publications: [start, end) in UNIX ns
    bad = [0]

    def probe(own: int) -> zenoh.handlers.Callback:
        def on_sample(sample) -> None:
            now = time.time_ns()
            try:
                state = VehicleState.decode(sample.payload.to_bytes())
            except ValueError:
                bad[0] += 1
                return
            if state.sysid == own:  # its own state, in its own cell: dropped, as by the agent
                return
            if window[0] <= state.stamp_ns < window[1]:
                with lock:
                    latencies.append(now - state.stamp_ns)

        return zenoh.handlers.Callback(on_sample, indirect=False)

    def drain(own: int, rings: list, *, late: bool = False) -> None:
        """Read what arrived since the last tick; ``late``: the states left after the window,
        received but of no meaningful age (counted, not timed)."""
        now = time.time_ns()
        for ring in rings:
            while (sample := ring.try_recv()) is not None:
                try:
                    state = VehicleState.decode(sample.payload.to_bytes())
                except ValueError:
                    bad[0] += 1
                    continue
                if state.sysid == own or not window[0] <= state.stamp_ns < window[1]:
                    continue
                if late:
                    after[0] += 1
                else:
                    ages.append(now - state.stamp_ns)

    sessions, publishers, subscribers, rings = [], [], [], []
    for i in indices:
        s = open_session(bus)
        sessions.append(s)
        cell = keys.cell_of(pos[i, 0], pos[i, 1], cell_m)
        publishers.append(s.declare_publisher(keys.state_key(mission, i + 1, cell)))
        is_probe = i % args["probe_every"] == 0
        exprs = ([keys.all_states(mission)] if layout == "all" else
                 [keys.cell_states(mission, c) for c in keys.cells_around(cell)])  # fmt: skip
        subs = [s.declare_subscriber(e, probe(i + 1) if is_probe else
                                     zenoh.handlers.RingChannel(1024)) for e in exprs]  # fmt: skip
        subscribers += subs
        rings.append([] if is_probe else subs)
    ready.wait()
    period_ns = int(1e9 / RATE_HZ)
    offset_ns = [int(period_ns * k / len(indices)) for k in range(len(indices))]
    t0 = time.time_ns() + period_ns
    warm_end = t0 + int(args["warmup_s"] * 1e9)
    end = warm_end + int(args["window_s"] * 1e9)
    window[:] = [warm_end, end]
    seq = 0
    lags = array.array("q")
    gc.freeze()  # the sessions and subscriptions set up above are permanent
    cpu_start = wall_start = None
    while True:
        base = t0 + seq * period_ns
        if base >= end:
            break
        if cpu_start is None and base >= warm_end:
            r = resource.getrusage(resource.RUSAGE_SELF)
            cpu_start, wall_start = r.ru_utime + r.ru_stime, time.monotonic()
        for k, (i, pub) in enumerate(zip(indices, publishers, strict=True)):
            due = base + offset_ns[k]
            delay = (due - time.time_ns()) / 1e9
            if delay > 0:
                time.sleep(delay)
            stamp = time.time_ns()
            if warm_end <= stamp < end:
                lags.append(stamp - due)
            x, y, z = pos[i]
            pub.put(VehicleState(i + 1, 1, seq, stamp, Phase.COVERING, (x, y, z),
                                 (0.0, 0.0, 0.0)).encode())  # fmt: skip
            drain(i + 1, rings[k])  # the agent's tick reads what arrived since the last one
        seq += 1
    r = resource.getrusage(resource.RUSAGE_SELF)
    cpu = r.ru_utime + r.ru_stime - cpu_start
    wall = time.monotonic() - wall_start
    time.sleep(0.5)  # the window's last states still in flight are counted (by their stamps)
    for k, i in enumerate(indices):
        drain(i + 1, rings[k], late=True)
    done.wait()  # nobody tears down (undeclares) while another still measures
    for sub in subscribers:
        sub.undeclare()
    for s in sessions:
        s.close()
    with lock:
        lat = np.frombuffer(latencies, dtype=np.int64)
    out.put({"lat_ns": lat.tobytes(), "lag_ns": lags.tobytes(), "age_ns": ages.tobytes(),
             "late": after[0], "cpu_s": cpu, "wall_s": wall, "bad": bad[0]})  # fmt: skip


def run(layout: str, args: argparse.Namespace) -> Result:
    with bus_router() as (endpoint, router):
        pos = grid(args.agents, args.spacing)
        shared = {"mission": f"bench{uuid.uuid4().hex[:8]}", "cell_m": args.cell,
                  "layout": layout, "router": endpoint, "warmup_s": args.warmup,
                  "window_s": args.window, "probe_every": args.probe_every}  # fmt: skip
        ctx = mp.get_context("spawn")
        ready = ctx.Barrier(args.procs + 1)
        done = ctx.Barrier(args.procs)
        out = ctx.Queue()
        chunks = np.array_split(np.arange(args.agents), args.procs)
        procs = [ctx.Process(target=worker, args=(c.tolist(), pos, shared, ready, done, out))
                 for c in chunks]  # fmt: skip
        for p in procs:
            p.start()
        ready.wait()
        time.sleep(1.0 / RATE_HZ + args.warmup)  # the bench's own schedule, not a sync
        router_cpu0, t0 = cpu_seconds(router.pid), time.monotonic()
        time.sleep(args.window)
        router_cpu = (cpu_seconds(router.pid) - router_cpu0) / (time.monotonic() - t0)
        results = [out.get(timeout=args.window + 120) for _ in procs]
        for p in procs:
            p.join(timeout=30)
    run.raw = results  # for a closer look from a shell

    def joined(name: str) -> np.ndarray:
        return np.concatenate([np.frombuffer(r[name], dtype=np.int64) for r in results]) / 1e6

    lat, lag, age = joined("lat_ns"), joined("lag_ns"), joined("age_ns")
    window = float(np.mean([r["wall_s"] for r in results]))
    workers_cpu = sum(r["cpu_s"] for r in results) / window
    expected = int(expected_senders(pos, args.cell, layout).sum() * RATE_HZ * args.window)
    received = len(lat) + len(age) + sum(r["late"] for r in results)
    return Result(
        layout=layout,
        agents=args.agents,
        procs=args.procs,
        window_s=round(window, 2),
        received=received,
        expected=expected,
        per_agent_hz=round(received / args.agents / window, 1),
        p50_ms=round(float(np.percentile(lat, 50)), 3),
        p99_ms=round(float(np.percentile(lat, 99)), 3),
        p999_ms=round(float(np.percentile(lat, 99.9)), 3),
        max_ms=round(float(lat.max()), 3),
        age_p50_ms=round(float(np.percentile(age, 50)), 3),
        age_p99_ms=round(float(np.percentile(age, 99)), 3),
        workers_cpu_cores=round(workers_cpu, 3),
        router_cpu_cores=round(router_cpu, 3),
        cpu_us_per_delivery=round(1e6 * (workers_cpu + router_cpu) / (received / window), 2),
        publish_lag_p99_ms=round(float(np.percentile(lag, 99)), 3),
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, default=100)
    parser.add_argument("--procs", type=int, default=4, help="worker processes (default 4)")
    parser.add_argument("--spacing", type=float, default=20.0, help="grid spacing, m")
    parser.add_argument("--cell", type=float, default=43.0, help="cell side, m (paper-live's)")
    parser.add_argument("--layouts", nargs="+", choices=("cells", "all"), default=["cells", "all"])
    parser.add_argument("--warmup", type=float, default=3.0)
    parser.add_argument("--window", type=float, default=20.0)
    parser.add_argument("--probe-every", type=int, default=10,
                        help="every K-th agent times arrivals (default 10)")  # fmt: skip
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    print(f"{args.agents} agents at {RATE_HZ:g} Hz in {args.procs} processes, one client session "
          f"each, through one bus-router; grid {args.spacing:g} m, cells {args.cell:g} m; "
          f"{os.cpu_count()} cores")  # fmt: skip
    results = []
    for layout in args.layouts:
        r = run(layout, args)
        results.append(r)
        loss = 1.0 - r.received / r.expected
        print(f"{layout:5s}: {r.per_agent_hz:7.1f} states/s per agent, loss {100 * loss:5.2f} %, "
              f"propagation p50 {r.p50_ms:.3f} p99 {r.p99_ms:.3f} p99.9 {r.p999_ms:.3f} max "
              f"{r.max_ms:.1f} ms, age at use p50 {r.age_p50_ms:.1f} p99 {r.age_p99_ms:.1f} ms; "
              f"CPU workers {r.workers_cpu_cores:.2f} + router "
              f"{r.router_cpu_cores:.2f} cores = {r.cpu_us_per_delivery:.1f} us per delivery; "
              f"publish lag p99 {r.publish_lag_p99_ms:.2f} ms")  # fmt: skip
    if args.json is not None:
        args.json.write_text(json.dumps([asdict(r) for r in results], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
